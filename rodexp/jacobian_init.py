"""Initial Jacobian J0 (paper Sec. 4.2): exploratory moves, least squares, simple guesses.

A core algorithm of the servo loop (:func:`rodexp.loop.initial_jacobian` and the loop's
exploration after a plan use it); it lives here, below every plugin, so that the core
imports no plugin.

The paper does not start from the identity: "the robot moves in the initial sampling area
(the motions are ensured not to be collinear and close to the starting point) to initialize
J0". :func:`axis_moves` gives the loop's moves (+a e_i, -a e_i along each DOF in turn),
:func:`exploratory_moves` a general plan of such moves (pairs, then mixed directions); the
caller applies them and records the feature changes, and :func:`jacobian_from_moves` fits J0
by least squares.

Shapes: U (n, q) one move u_i per row, Y (n, p) the feature changes y_i, J0 (p, q), with
``y_i ~ J0 u_i``, i.e. ``Y ~ U J0^T``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = [
    "axis_moves",
    "exploratory_moves",
    "jacobian_from_moves",
    "identity_jacobian",
    "random_jacobian",
    "zero_jacobian",
]


def axis_moves(amplitude: np.ndarray) -> list[np.ndarray]:
    """The 2q moves ``+a_i e_i, -a_i e_i`` for i = 1..q, in that order (each DOF out and
    back): amplitude (q,) the per-DOF a_i (m or rad) -> 2q moves u (q,). Their span is
    every DOF direction, and applied one after the other they end where they started."""
    a = np.asarray(amplitude, dtype=float).reshape(-1)
    moves = []
    for i in range(2 * a.size):
        u = np.zeros(a.size)
        u[i // 2] = a[i // 2] if i % 2 == 0 else -a[i // 2]
        moves.append(u)
    return moves


def exploratory_moves(
    q: int,
    n_moves: int,
    amplitude_linear: float,
    amplitude_angular: float,
    is_angular: Sequence[bool] | np.ndarray | None = None,
    rng: np.random.Generator | int | None = None,
) -> np.ndarray:
    """Small, non-collinear motion increments ``U: (n_moves, q)`` around the start.

    For ``n_moves >= 2q`` the moves come in pairs ``+d, -d`` so that, applied one after the
    other as increments, the grippers return to the start after every pair and never leave a
    box of one amplitude around it. The first ``q`` pairs move one DOF each
    (``d = a_i e_i``); further pairs mix all DOFs, ``d_i = a_i x_i`` with ``x`` uniform on the
    unit sphere (a fresh direction per pair; an odd ``n_moves`` drops the last ``-d``). For
    ``q <= n_moves < 2q`` the moves are ``+a_1 e_1 .. +a_q e_q`` then ``-a_1 e_1, ...``.
    Either way the set contains the ``q`` axis moves, so it has rank q (non-collinear).

    q: number of DOFs; n_moves >= q: number of increments; amplitude_linear (m) and
    amplitude_angular (rad): per-axis amplitude ``a_i``; is_angular: (q,) bools, True for
    rotational DOFs (default: all linear); rng: a Generator or seed for the mixed moves.
    """
    q = int(q)
    n_moves = int(n_moves)
    if q < 1:
        raise ValueError(f"q must be >= 1, got {q}")
    if n_moves < q:
        raise ValueError(f"n_moves must be >= q = {q} to span every DOF direction, got {n_moves}")
    if not (amplitude_linear > 0 and np.isfinite(amplitude_linear)):
        raise ValueError(
            f"amplitude_linear must be a positive number of metres, got {amplitude_linear}"
        )
    if not (amplitude_angular > 0 and np.isfinite(amplitude_angular)):
        raise ValueError(
            f"amplitude_angular must be a positive number of radians, got {amplitude_angular}"
        )
    mask = np.zeros(q, dtype=bool) if is_angular is None else np.asarray(is_angular, dtype=bool)
    if mask.shape != (q,):
        raise ValueError(f"is_angular must have shape (q,) = ({q},), got {mask.shape}")
    a = np.where(mask, float(amplitude_angular), float(amplitude_linear))
    rng = np.random.default_rng(rng)

    axes = a[:, None] * np.eye(q)
    if n_moves < 2 * q:
        # Too few moves for a +/- pair on every axis: +e_1 .. +e_q, then -e_1, -e_2, ...
        return np.concatenate([axes, -axes])[:n_moves]
    dirs: list[np.ndarray] = []
    for i in range(q):
        dirs += [axes[i], -axes[i]]
    while len(dirs) < n_moves:
        x = rng.standard_normal(q)
        x /= np.linalg.norm(x)
        dirs += [a * x, -a * x]
    return np.array(dirs[:n_moves])


def jacobian_from_moves(U: np.ndarray, Y: np.ndarray, rtol: float = 1e-10) -> np.ndarray:
    """Least-squares J0 from moves: ``J0 = argmin_J sum_i |y_i - J u_i|^2 = Y^T pinv(U)^T``.

    U: (n, q) moves, Y: (n, p) feature changes -> J0: (p, q). Exact (to rounding) for a
    linear map and moves of rank q. Raises ValueError if the moves span fewer than q
    directions (singular values of U below ``rtol * sigma_max``): J0 would not be identified.
    """
    U = np.asarray(U, dtype=float)
    Y = np.asarray(Y, dtype=float)
    if U.ndim != 2 or Y.ndim != 2:
        raise ValueError(f"U and Y must be 2-D (n, q) and (n, p), got {U.shape} and {Y.shape}")
    if U.shape[0] != Y.shape[0]:
        raise ValueError(
            f"U and Y must have one row per move, got {U.shape[0]} and {Y.shape[0]} rows"
        )
    if not (np.all(np.isfinite(U)) and np.all(np.isfinite(Y))):
        raise ValueError("U and Y must be finite")
    q = U.shape[1]
    s = np.linalg.svd(U, compute_uv=False)
    rank = int(np.sum(s > rtol * s[0])) if s.size and s[0] > 0 else 0
    if rank < q:
        raise ValueError(
            f"the moves span only {rank} of q = {q} directions; J0 needs at least q "
            "non-collinear moves"
        )
    return (np.linalg.pinv(U, rcond=rtol) @ Y).T


def identity_jacobian(p: int, q: int, scale: float = 1.0) -> np.ndarray:
    """``scale * eye(p, q)``: the simple start the paper improves on. (p, q)."""
    return float(scale) * np.eye(int(p), int(q))


def zero_jacobian(p: int, q: int) -> np.ndarray:
    """``zeros((p, q))``: no prior knowledge; every estimator's first update is then R1."""
    return np.zeros((int(p), int(q)))


def random_jacobian(
    p: int, q: int, scale: float = 1.0, rng: np.random.Generator | int | None = None
) -> np.ndarray:
    """Gaussian entries with standard deviation ``scale / sqrt(q)`` (unit-gain rows). (p, q)."""
    rng = np.random.default_rng(rng)
    return float(scale) / np.sqrt(int(q)) * rng.standard_normal((int(p), int(q)))
