"""The paper authors' rod model (their simulation, Sec. 5.1), re-implemented for comparison.

The tangent angle is a linear term plus ``n_modes`` Fourier modes,

    theta(s) = a0 + a1 s + sum_k (b_k sin(2 pi k s) + c_k cos(2 pi k s)),   s in [0, 1],

and the coefficients minimise the bending energy ``1/2 int EI theta'^2 ds`` subject to the four
clamping constraints (the two end angles and the end position ``int (cos, sin) theta ds``),
solved with SciPy's SLSQP. Unlike the authors' code this version is vectorised: the energy is
a constant quadratic form, and the constraints and all gradients are analytic on a trapezoidal
quadrature grid. It is here as the baseline of ``bench_sim`` (speed and accuracy), not as the
simulator: with four modes it cannot represent strongly bent shapes well.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from rodexp.interfaces import SolverError

__all__ = ["PaperFourierSolver"]


class PaperFourierSolver:
    """Minimum bending energy with a Fourier tangent angle (``2 + 2 n_modes`` coefficients).

    ``solve(ends)`` returns the (N, 2) centerline in metres at ``n_points`` equidistant
    arc-length positions; the last coefficients are kept as the warm start of the next solve.
    """

    def __init__(
        self,
        length_m: float,
        n_points: int = 100,
        n_modes: int = 4,
        stiffness=1.0,
        ftol: float = 1e-8,
        maxiter: int = 500,
    ) -> None:
        self.length_m = float(length_m)
        self.n_points = int(n_points)
        self.n_modes = int(n_modes)
        s = np.linspace(0.0, 1.0, self.n_points)
        self.s = s
        cols = [np.ones_like(s), s]
        dcols = [np.zeros_like(s), np.ones_like(s)]
        for k in range(1, self.n_modes + 1):
            w = 2.0 * np.pi * k
            cols += [np.sin(w * s), np.cos(w * s)]
            dcols += [w * np.cos(w * s), -w * np.sin(w * s)]
        self.Phi = np.stack(cols, axis=1)  # (M, P)
        dPhi = np.stack(dcols, axis=1)
        h = s[1] - s[0]
        wq = np.full(self.n_points, h)
        wq[0] = wq[-1] = 0.5 * h
        self.wq = wq  # trapezoid weights
        ei = np.broadcast_to(np.asarray(stiffness, float), (self.n_points,))
        ei = ei / ei.mean()
        self.Q = dPhi.T @ (dPhi * (wq * ei)[:, None])  # energy = 1/2 a^T Q a
        self.ftol = float(ftol)
        self.maxiter = int(maxiter)
        self.coef_: np.ndarray | None = None
        self.last_nit = 0
        # cumulative trapezoid matrix for the output points
        self._h = h

    def theta(self, coef: np.ndarray) -> np.ndarray:
        return self.Phi @ coef

    def fit_theta(self, theta_at_points: np.ndarray) -> np.ndarray:
        """Least-squares coefficients of an angle profile sampled at the ``n_points``."""
        coef, *_ = np.linalg.lstsq(self.Phi, theta_at_points, rcond=None)
        return coef

    def points(self, coef: np.ndarray, p0) -> np.ndarray:
        th = self.theta(coef)
        c, s = np.cos(th), np.sin(th)
        pts = np.zeros((self.n_points, 2))
        pts[1:, 0] = np.cumsum(0.5 * (c[1:] + c[:-1])) * self._h
        pts[1:, 1] = np.cumsum(0.5 * (s[1:] + s[:-1])) * self._h
        return pts * self.length_m + np.asarray(p0[:2], float)

    def solve(self, ends, coef0: np.ndarray | None = None) -> np.ndarray:
        (x0, y0, a0), (x1, y1, a1) = ends
        L = self.length_m
        dx, dy = (x1 - x0) / L, (y1 - y0) / L
        P = self.Phi.shape[1]
        if coef0 is None:
            coef0 = self.coef_
        if coef0 is None:
            coef0 = np.zeros(P)
            coef0[0] = a0
            coef0[1] = a1 - a0
            coef0[2] = 0.5  # a first bump so that a compressed rod is not straight
        Phi, wq, Q = self.Phi, self.wq, self.Q
        phi0, phi1 = Phi[0], Phi[-1]

        def f(a):
            return 0.5 * a @ Q @ a

        def df(a):
            return Q @ a

        def cons(a):
            th = Phi @ a
            return np.array(
                [
                    phi0 @ a - a0,
                    phi1 @ a - a1,
                    wq @ np.cos(th) - dx,
                    wq @ np.sin(th) - dy,
                ]
            )

        def dcons(a):
            th = Phi @ a
            return np.vstack(
                [phi0, phi1, -(wq * np.sin(th)) @ Phi, (wq * np.cos(th)) @ Phi]
            )

        res = minimize(
            f,
            np.asarray(coef0, float),
            jac=df,
            method="SLSQP",
            constraints=[{"type": "eq", "fun": cons, "jac": dcons}],
            options={"ftol": self.ftol, "maxiter": self.maxiter},
        )
        if not res.success or np.max(np.abs(cons(res.x))) > 1e-6:
            raise SolverError(f"paper Fourier SLSQP failed: {res.message}")
        self.coef_ = res.x
        self.last_nit = int(res.nit)
        return self.points(res.x, (x0, y0))
