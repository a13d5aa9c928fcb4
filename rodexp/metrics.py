"""Metrics of the paper (eq. 13, 16) and the convergence test.

All functions are pure. Shapes: c, c_star (N, 2) or (2N,); s, s_hat (p,); J (p, q); u (q,).
"""

from __future__ import annotations

import numpy as np


def t1(s: np.ndarray, s_hat: np.ndarray) -> float:
    """T1 = ||s_k - s_hat_k||, s_hat integrated open loop along the trajectory (eq. 13).

    The paper writes s_hat_k = s_hat_{k-1} + J_k u_k. If J_k is the estimate *after* the
    update with (u_k, y_k), every secant update has J_k u_k = y_k, so s_hat_k = s_k and T1
    is zero by construction (measured: exactly 0 for r1, sr1, dfp, bfgs). rodexp integrates
    with the a-priori estimate, s_hat_k = s_hat_{k-1} + J_{k-1} u_k, so T1 is the drift of
    the accumulated one-step prediction errors (the same choice as for T2).
    """
    return float(np.linalg.norm(np.asarray(s) - np.asarray(s_hat)))


def t2(y: np.ndarray, J_prior: np.ndarray, u: np.ndarray) -> float:
    """T2 = ||y_k - J_{k-1} u_k||, the one-step prediction error of the a-priori estimate.

    With the a-posteriori J_k any secant update satisfies J_k u_k = y_k, so T2 would be
    zero by construction (the paper does not say which J it uses); rodexp
    computes T2 with the estimate from *before* the update with (u_k, y_k).
    """
    return float(np.linalg.norm(np.asarray(y) - np.asarray(J_prior) @ np.asarray(u)))


def t3(c: np.ndarray, c_star: np.ndarray) -> float:
    """T3 = ||c_k - c*|| in centerline space (flattened, Euclidean), not in feature space."""
    return float(np.linalg.norm(np.ravel(c) - np.ravel(c_star)))


def rms_point_error(c: np.ndarray, c_star: np.ndarray) -> float:
    """Root-mean-square distance between corresponding points: T3 / sqrt(N)."""
    n_points = np.size(c) // 2
    return t3(c, c_star) / np.sqrt(max(n_points, 1))


def converged(c: np.ndarray, c_star: np.ndarray, tol: float) -> bool:
    """The convergence test used by ``deform``: RMS point error <= ``tol``.

    The paper gives no convergence threshold. rodexp states it as an RMS distance per point
    in the centerline's units, ``tol = tol_rel * rod length`` in the direct path (metres) or
    a number of pixels with a camera, so that it does not depend on N.
    """
    return rms_point_error(c, c_star) <= tol
