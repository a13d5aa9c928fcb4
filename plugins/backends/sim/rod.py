"""Quasi-static planar inextensible elastica, both ends clamped (position and tangent angle).

The model follows Wakamatsu et al. (1995): the rod takes the shape of minimum bending energy
(optionally plus in-plane gravity) among all inextensible curves of length L whose ends sit
at the grasped poses. Nothing here knows about robots or plugins; see ``backend.py``.

Discretisation
--------------
``n = N - 1`` straight segments of equal length ``h = L / n`` with tangent angles
``theta_1 .. theta_n``; the ``N`` points are ``p_k = p_0 + h * sum_{i<=k} (cos, sin)(theta_i)``.
The clamped tangents enter as the fixed boundary angles ``theta_0 = a0`` and
``theta_{n+1} = a1``. The discrete bending energy is

    E = sum_{j=0..n} EI_j / (2 l_j) (theta_{j+1} - theta_j)^2,

the turning angle at node j over its Voronoi length ``l_j`` (``h`` inside, ``h/2`` at the two
clamped ends, which keeps the scheme second-order accurate). ``EI_j`` is the bending stiffness
at point j (uniform or any profile). Gravity (acceleration ``g`` along -y, linear density
``rho``) adds ``rho g h sum_i y_mid_i`` over segment midpoints; its Hessian in theta is
diagonal. The end position gives two equality constraints
``h sum cos theta = x1 - x0``, ``h sum sin theta = y1 - y0``.

Everything is solved in dimensionless form (lengths / L, stiffness / mean EI), so
*without gravity the shape does not depend on the stiffness scale, only on its profile*;
with gravity it depends on ``rho g L^3 / EI``.

Solver
------
Stationary points satisfy the KKT equations. Their Newton matrix is ``[[H, A^T], [A, 0]]``
with ``H`` tridiagonal (bending is a chain, gravity and the constraint curvature are
diagonal) and ``A`` the 2 x n constraint Jacobian. Each iteration solves
``H X = [grad E, A^T]`` with LAPACK's tridiagonal LU ``dgttrf``/``dgttrs`` (O(N)) and a
2 x 2 Schur complement ``S = A H^-1 A^T`` for the multipliers (the end forces).

A real rod rests at a local *minimum* of energy, not just a stationary point. A minimum has a
reduced Hessian (H on the tangent space of the constraints) that is positive definite, i.e.
KKT inertia (n positive, 2 negative). By Haynsworth's inertia additivity this inertia is
``inertia(H) + inertia(-S)``; the negative eigenvalues of the tridiagonal H are counted from
the pivot signs of its LDL^T factorisation (Sylvester), so the check is O(N) as well.

* ``solve(..., theta_init=...)`` (warm start): plain Newton from the previous solution; if
  it fails to converge or lands on an unstable stationary point (e.g. the antisymmetric
  buckling branch), it falls back to the downhill method starting from the previous shape:
  a snap-through is physical.
* Downhill method (cold start and fallback): SQP with inertia correction (``H + delta K``,
  K the bending Hessian, until the KKT inertia is right, so each step is a descent direction
  of the exact penalty merit function ``E + nu ||c||``), steps projected back onto the end
  constraint, Armijo backtracking, and a curvilinear step along a direction of negative
  curvature (inverse iteration through the same O(N) KKT solve) to leave saddles and folds.
  Cold starts run it from a few smooth guesses and keep the lowest-energy minimum; if the
  descent after a fold stalls in the flat bottleneck, the same multi-start (plus the
  previous shape) decides where the rod lands.
* Each KKT solve is polished by iterative refinement: H alone can be nearly singular (loops,
  folds) while the KKT matrix is not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import lapack

from rodexp.interfaces import InfeasibleCommandError, SolverError

__all__ = [
    "RodModel",
    "RodSolution",
    "stiffness_profile",
    "check_reachable",
]

_dgtsv = lapack.dgtsv
_dgttrf = lapack.dgttrf
_dgttrs = lapack.dgttrs
_dpttrf = lapack.dpttrf


def stiffness_profile(kind: str, n_points: int, end_ratio: float = 1.0) -> np.ndarray:
    """Relative bending stiffness at the ``n_points`` points of the rod (mean 1).

    ``kind``: ``"uniform"``; ``"linear"`` (EI goes linearly from 1 at end 0 to ``end_ratio``
    at end 1); ``"exponential"`` (geometric taper to ``end_ratio``).
    """
    s = np.linspace(0.0, 1.0, n_points)
    if end_ratio <= 0:
        raise ValueError(f"stiffness end ratio must be > 0, got {end_ratio}")
    if kind == "uniform":
        ei = np.ones(n_points)
    elif kind == "linear":
        ei = 1.0 + (end_ratio - 1.0) * s
    elif kind == "exponential":
        ei = end_ratio**s
    else:
        raise ValueError(
            f"unknown stiffness profile {kind!r}; choose 'uniform', 'linear' or 'exponential'"
        )
    return ei / ei.mean()


def check_reachable(ends, length_m: float, max_ratio: float = 0.99) -> float:
    """Raise InfeasibleCommandError when the ends are farther apart than ``max_ratio * L``.

    Returns the end distance in metres.
    """
    (x0, y0, _), (x1, y1, _) = ends
    dist = float(np.hypot(x1 - x0, y1 - y0))
    if not np.isfinite(dist):
        raise InfeasibleCommandError(f"rod end poses are not finite: {ends!r}")
    limit = max_ratio * length_m
    if dist > limit:
        raise InfeasibleCommandError(
            f"rod ends {dist:.4g} m apart on a {length_m:.4g} m rod "
            f"(max allowed {limit:.4g} m)"
        )
    return dist


@dataclass
class RodSolution:
    """A solved equilibrium. ``theta`` (n,), ``mu`` (2,) dimensionless multipliers."""

    theta: np.ndarray
    mu: np.ndarray
    points: np.ndarray  # (N, 2) metres
    energy_J: float
    stable: bool
    iterations: int
    method: str  # "newton" | "descent" (fallback from a warm start) | "cold"
    info: dict = field(default_factory=dict)


class RodModel:
    """Discrete clamped-clamped elastica of length ``length_m`` with ``n_points`` points.

    ``stiffness``: bending stiffness EI in N m^2, a scalar or an array of length
    ``n_points`` (EI at each point). ``linear_density_kgpm`` and ``gravity_mps2`` (acting along
    -y) add gravity; with ``gravity_mps2 = 0`` only the profile of EI matters.
    """

    def __init__(
        self,
        length_m: float,
        n_points: int = 100,
        stiffness=1.0,
        linear_density_kgpm: float = 0.0,
        gravity_mps2: float = 0.0,
        tol: float = 1e-9,
        max_newton_iter: int = 12,
        max_descent_iter: int = 200,
    ) -> None:
        if length_m <= 0:
            raise ValueError(f"rod length must be > 0, got {length_m}")
        if n_points < 4:
            raise ValueError(f"n_points must be >= 4, got {n_points}")
        self.length_m = float(length_m)
        self.n_points = int(n_points)
        n = self.n = self.n_points - 1
        self.h = 1.0 / n
        ei = np.broadcast_to(np.asarray(stiffness, dtype=float), (self.n_points,)).copy()
        if np.any(~np.isfinite(ei)) or np.any(ei <= 0):
            raise ValueError("stiffness must be finite and > 0 everywhere")
        self.ei_ref = float(ei.mean())  # N m^2
        ei_rel = ei / self.ei_ref
        vor = np.full(n + 1, self.h)
        vor[0] = vor[-1] = 0.5 * self.h
        self.w = ei_rel / vor  # (n+1,) node weights
        self.kd = self.w[:-1] + self.w[1:]  # bending Hessian diagonal (n,)
        self.ko = -self.w[1:-1].copy()  # off-diagonal (n-1,)
        self._ko2 = (self.ko * self.ko).tolist()
        self.gamma = float(linear_density_kgpm * gravity_mps2 * self.length_m**3 / self.ei_ref)
        j = np.arange(n)
        self.gw = self.gamma * self.h**2 * (n - j - 0.5)  # gravity weights (n,)
        self.tol = float(tol)
        self.stall_tol = 10.0 * self.tol
        self.res_tol = 1e-11 * float(np.max(self.w))
        self.max_newton_iter = int(max_newton_iter)
        self.max_descent_iter = int(max_descent_iter)
        self._A = np.empty((2, n))
        self._B = np.empty((n, 3), order="F")
        self.energy_scale_J = self.ei_ref / self.length_m

    # ------------------------------------------------------------------ basics
    def _bc(self, ends):
        (x0, y0, a0), (x1, y1, a1) = ends
        L = self.length_m
        return float(a0), float(a1), (x1 - x0) / L, (y1 - y0) / L

    def energy(self, theta: np.ndarray, a0: float, a1: float) -> float:
        """Dimensionless energy (multiply by ``energy_scale_J`` for joules), up to the
        gravity potential of end 0 which does not depend on the shape."""
        diff = np.empty(self.n + 1)
        diff[0] = theta[0] - a0
        diff[1:-1] = np.diff(theta)
        diff[-1] = a1 - theta[-1]
        e = 0.5 * float(np.dot(self.w * diff, diff))
        if self.gamma:
            e += float(np.dot(self.gw, np.sin(theta)))
        return e

    def points(self, theta: np.ndarray, p0) -> np.ndarray:
        """(N, 2) centerline in metres from angles and the position of end 0."""
        pts = np.empty((self.n_points, 2))
        step = self.length_m * self.h
        pts[0] = p0[0], p0[1]
        pts[1:, 0] = p0[0] + step * np.cumsum(np.cos(theta))
        pts[1:, 1] = p0[1] + step * np.cumsum(np.sin(theta))
        return pts

    def _grad(self, theta, c, a0, a1):
        diff = np.empty(self.n + 1)
        diff[0] = theta[0] - a0
        diff[1:-1] = theta[1:] - theta[:-1]
        diff[-1] = a1 - theta[-1]
        wd = self.w * diff
        g = wd[:-1] - wd[1:]
        if self.gamma:
            g += self.gw * c
        return g

    def _hess_diag(self, c, s, mu):
        h = self.h
        hd = self.kd - (mu[0] * h) * c - (mu[1] * h) * s
        if self.gamma:
            hd -= self.gw * s
        return hd

    def _neg_pivots(self, hd, ko=None) -> int:
        """Number of negative pivots of LDL^T of the tridiagonal (hd, ko); -1 if singular.

        By Sylvester's law of inertia this is the number of negative eigenvalues of H.
        """
        if ko is None:
            ko, e2 = self.ko, self._ko2
        else:
            e2 = (ko * ko).tolist()
        if _dpttrf(hd, ko)[2] == 0:
            return 0  # positive definite (LAPACK's LDL^T succeeded): the common case
        d = hd.tolist()
        D = d[0]
        if D == 0.0:
            return -1
        neg = 1 if D < 0 else 0
        for i in range(1, len(d)):
            D = d[i] - e2[i - 1] / D
            if D == 0.0:
                return -1
            if D < 0:
                neg += 1
        return neg

    @staticmethod
    def _pos_eigs_2x2(S) -> int:
        """Positive eigenvalues of the symmetric 2 x 2 ``S``; -1 when numerically ambiguous
        (S nearly singular: H close to singular, e.g. at a fold), which callers treat as
        'not known to be stable'."""
        det = S[0, 0] * S[1, 1] - 0.25 * (S[0, 1] + S[1, 0]) ** 2
        tr = S[0, 0] + S[1, 1]
        if abs(det) <= 1e-12 * (abs(S[0, 0]) + abs(S[1, 1])) ** 2:
            return -1
        if det < 0:
            return 1
        return 2 if tr > 0 else 0

    def _kkt_step(self, theta, mu, g, cx, cy, c, s, delta=0.0, refine=True):
        """Newton/SQP step: solves [[H, A^T], [A, 0]] [d; mu_new] = [-g; -c] in O(N).

        H is factorised once (LAPACK dgttrf, tridiagonal LU); the multipliers come from the
        2 x 2 Schur complement S = A H^-1 A^T. H alone may be nearly singular while the KKT
        matrix is not (a loop, a rod close to a fold), which costs accuracy through S, so with
        ``refine`` the step is polished by iterative refinement on the full KKT residual.
        ``delta`` > 0 adds ``delta`` times the bending Hessian K (the rod's own metric, so the
        shift is scale-aware at any N): H + delta K, still tridiagonal.
        Returns (d, mu_new, hd, S) or None when H or S is singular; the off-diagonal of the
        shifted matrix is ``self.ko * (1 + delta)``.
        """
        h = self.h
        hd = self._hess_diag(c, s, mu)
        if delta:
            hd += delta * self.kd
            ko = self.ko * (1.0 + delta)
        else:
            ko = self.ko
        A = self._A
        np.multiply(s, -h, out=A[0])
        np.multiply(c, h, out=A[1])
        dl, dd, du, du2, ipiv, info = _dgttrf(ko, hd, ko)
        if info != 0:
            return None
        B = self._B
        B[:, 0] = g
        B[:, 1:] = A.T
        X, info = _dgttrs(dl, dd, du, du2, ipiv, B)
        if info != 0:
            return None
        AX = A @ X  # (2, 3): A H^-1 [g, A^T]
        s00, s01, s10, s11 = AX[0, 1], AX[0, 2], AX[1, 1], AX[1, 2]
        det = s00 * s11 - s01 * s10
        if not math.isfinite(det) or abs(det) < 1e-300:
            return None
        r0, r1_ = cx - AX[0, 0], cy - AX[1, 0]
        m0 = (s11 * r0 - s01 * r1_) / det
        m1 = (s00 * r1_ - s10 * r0) / det
        d = X[:, 1] * (-m0)
        d -= X[:, 2] * m1
        d -= X[:, 0]
        if refine:
            tol1 = 1e-11 * (1.0 + float(np.abs(g).max()))
            ax, ay = A[0], A[1]
            for _ in range(3):
                Hd = hd * d
                Hd[:-1] += ko * d[1:]
                Hd[1:] += ko * d[:-1]
                res1 = -(g + Hd + ax * m0 + ay * m1)
                e0, e1 = -(cx + ax @ d), -(cy + ay @ d)
                if float(np.abs(res1).max()) <= tol1 and max(abs(e0), abs(e1)) <= 1e-14:
                    break
                Y, info = _dgttrs(dl, dd, du, du2, ipiv, res1)
                if info != 0:
                    break
                AY = A @ Y
                q0, q1 = AY[0] - e0, AY[1] - e1
                dm0 = (s11 * q0 - s01 * q1) / det
                dm1 = (s00 * q1 - s10 * q0) / det
                d = d + Y - X[:, 1] * dm0 - X[:, 2] * dm1
                m0 += dm0
                m1 += dm1
        S = np.array([[s00, s01], [s10, s11]])
        return d, np.array([m0, m1]), hd, S

    def kkt_inertia_ok(self, theta, mu, a0: float, a1: float) -> bool:
        """True when the KKT matrix at (theta, mu) has inertia (n, 2): a strict local minimum."""
        c, s = np.cos(theta), np.sin(theta)
        hd = self._hess_diag(c, s, mu)
        return self._inertia_ok(hd, theta, c, s)

    def _inertia_ok(self, hd, theta, c, s) -> bool:
        neg = self._neg_pivots(hd)
        if neg < 0:
            return False
        h = self.h
        ax, ay = -h * s, h * c
        B = np.column_stack([ax, ay])
        _, _, _, X, info = _dgtsv(self.ko, hd, self.ko, B)
        if info != 0:
            return False
        S = np.array([[ax @ X[:, 0], ax @ X[:, 1]], [ay @ X[:, 0], ay @ X[:, 1]]])
        pos = self._pos_eigs_2x2(S)
        return pos >= 0 and neg + pos == 2

    def reduced_hessian_eigs(self, theta, mu) -> np.ndarray:
        """Eigenvalues of the reduced Hessian Z^T H Z (dense; for tests and diagnostics)."""
        c, s = np.cos(theta), np.sin(theta)
        Z, Hd = self._dense_reduced(theta, mu, c, s)
        return np.linalg.eigvalsh(Z.T @ Hd @ Z)

    def _dense_reduced(self, theta, mu, c, s):
        hd = self._hess_diag(c, s, mu)
        Hd = np.diag(hd) + np.diag(self.ko, 1) + np.diag(self.ko, -1)
        A = np.vstack([-self.h * s, self.h * c])
        q, _ = np.linalg.qr(A.T, mode="complete")
        return q[:, 2:], Hd

    # ------------------------------------------------------------------ solvers
    def _residual(self, theta, a0, a1, dx, dy):
        c, s = np.cos(theta), np.sin(theta)
        cx = self.h * c.sum() - dx
        cy = self.h * s.sum() - dy
        return c, s, cx, cy

    def _newton(self, theta, mu, a0, a1, dx, dy):
        theta = theta.copy()
        mu = np.asarray(mu, dtype=float).copy()
        near = False
        for it in range(1, self.max_newton_iter + 1):
            c, s, cx, cy = self._residual(theta, a0, a1, dx, dy)
            g = self._grad(theta, c, a0, a1)
            step = self._kkt_step(theta, mu, g, cx, cy, c, s, refine=near)
            if step is None:
                return None
            d, mu, hd, S = step
            dmax = float(np.abs(d).max())
            if not near and dmax < 1e-5:
                near = True  # from now on polish each step (accuracy near convergence)
            if not np.isfinite(dmax) or dmax > 1.0:
                return None
            theta += d
            if dmax < self.tol:
                neg = self._neg_pivots(hd)
                pos = self._pos_eigs_2x2(S)
                stable = neg >= 0 and pos >= 0 and neg + pos == 2
                return theta, mu, it, stable
        return None

    def _ls_multipliers(self, g, c, s) -> np.ndarray:
        """argmin_mu ||grad E + A^T mu|| (2 x 2 normal equations, O(N))."""
        h = self.h
        ax, ay = -h * s, h * c
        m00, m01, m11 = ax @ ax, ax @ ay, ay @ ay
        b0, b1 = -(ax @ g), -(ay @ g)
        det = m00 * m11 - m01 * m01
        if abs(det) < 1e-300:
            return np.zeros(2)
        return np.array([(m11 * b0 - m01 * b1) / det, (m00 * b1 - m01 * b0) / det])

    def _kkt_res(self, g, s, c, mu) -> float:
        """Max-norm of the Lagrangian gradient grad E + A^T mu."""
        return float(np.max(np.abs(g - (mu[0] * self.h) * s + (mu[1] * self.h) * c)))

    def _merit(self, theta, a0, a1, dx, dy, nu):
        c, s, cx, cy = self._residual(theta, a0, a1, dx, dy)
        return self.energy(theta, a0, a1) + nu * np.hypot(cx, cy)

    def _descend(self, theta, a0, a1, dx, dy, mu=None):
        """Downhill SQP with inertia correction; returns (theta, mu, iterations)."""
        theta = np.array(theta, dtype=float)
        nu = 1.0
        escapes = 0
        delta_prev = 0.0
        for it in range(1, self.max_descent_iter + 1):
            c, s, cx, cy = self._residual(theta, a0, a1, dx, dy)
            g = self._grad(theta, c, a0, a1)
            # least-squares multipliers at this iterate: the Hessian of the Lagrangian (and
            # so the curvature test) must not use a stale estimate
            mu = self._ls_multipliers(g, c, s)
            delta = 0.0
            step = None
            for _ in range(40):
                step = self._kkt_step(theta, mu, g, cx, cy, c, s, delta)
                if step is not None:
                    d, mu_new, hd, S = step
                    neg = self._neg_pivots(hd, self.ko * (1.0 + delta) if delta else None)
                    pos = self._pos_eigs_2x2(S)
                    if neg >= 0 and pos >= 0 and neg + pos == 2:
                        break
                delta = max(1e-4, 0.33 * delta_prev) if delta == 0.0 else 8.0 * delta
                step = None
            if step is None:
                raise SolverError("rod equilibrium: inertia correction failed")
            delta_prev = delta
            d, mu_new, hd, S = step
            dmax = float(np.max(np.abs(d)))
            cnorm = float(np.hypot(cx, cy))
            if delta == 0.0 and cnorm < 1e-10 and (
                dmax < self.stall_tol or self._kkt_res(g, s, c, mu_new) < self.res_tol
            ):
                return theta + d, mu_new, it
            nu = max(nu, 2.0 * float(np.hypot(*mu_new)) + 1e-3)
            phi0 = self.energy(theta, a0, a1) + nu * cnorm
            slope = min(float(g @ d) - nu * cnorm, 0.0)
            v, kappa = None, 0.0
            if delta > 0.0:
                # the unshifted KKT matrix has the wrong inertia: there is a direction of
                # negative curvature on the constraints' tangent space; follow it downhill
                hd0 = self._hess_diag(c, s, mu)
                v, kappa = self._neg_curvature(hd0, c, s, d + 1e-3 * self._pert())
                if kappa < 0.0:
                    if g @ v > 0:
                        v = -v
                    v *= 0.3
                    kappa *= 0.09
                else:
                    v = None
                    if dmax < self.stall_tol and cnorm < 1e-10:
                        escapes += 1
                        if escapes > 10:
                            raise SolverError("rod equilibrium: stuck on a saddle")
                        theta = theta + 1e-3 * (-1.0) ** escapes * self._pert()
                        continue
            if v is None:
                # cap the step: angles should not jump by more than ~0.5 rad in one go
                alpha = min(1.0, 0.5 / dmax) if dmax > 0 else 1.0
            else:
                alpha = 1.0
            accepted = False
            if v is None and delta == 0.0 and -slope <= 1e-11 * (1.0 + abs(phi0)):
                # predicted decrease below round-off: a plain Newton step near a minimum
                alpha = 0.0
            while alpha > 1e-8:
                if v is None:
                    trial = self._project(theta + alpha * d, dx, dy)
                    bound = phi0 + 1e-4 * alpha * slope
                    if self._merit(trial, a0, a1, dx, dy, nu) <= bound:
                        accepted = True
                        break
                else:
                    # near a fold the energy is cubic along v: try both senses
                    bound = phi0 + 1e-4 * alpha * alpha * (slope + 0.5 * kappa)
                    for sense in (1.0, -1.0):
                        trial = self._project(
                            theta + alpha * alpha * d + sense * alpha * v, dx, dy
                        )
                        if self._merit(trial, a0, a1, dx, dy, nu) <= bound:
                            accepted = True
                            break
                    if accepted:
                        break
                alpha *= 0.5
            if not accepted:
                if delta == 0.0 and dmax < 1e-4:
                    trial = theta + d  # Maratos effect near a minimum: take the full step
                    alpha = 1.0
                elif v is not None and escapes < 10:
                    escapes += 1
                    theta = self._project(
                        theta + 1e-3 * (-1.0) ** escapes * self._pert(), dx, dy
                    )
                    continue
                else:
                    raise SolverError("rod equilibrium: line search failed")
            theta = trial
        raise SolverError(
            f"rod equilibrium did not converge in {self.max_descent_iter} descent iterations"
        )

    def _project(self, theta, dx, dy, iters: int = 3):
        """Min-norm Gauss-Newton projection of the angles back onto the end constraint."""
        h = self.h
        for _ in range(iters):
            c, s = np.cos(theta), np.sin(theta)
            r = np.array([h * c.sum() - dx, h * s.sum() - dy])
            if np.hypot(*r) < 1e-13:
                break
            A = np.vstack([-h * s, h * c])
            try:
                theta = theta - A.T @ np.linalg.solve(A @ A.T, r)
            except np.linalg.LinAlgError:
                break
        return theta

    def _pert(self) -> np.ndarray:
        """A smooth, deterministic angle perturbation of unit size (breaks symmetries)."""
        sm = (np.arange(self.n) + 0.5) / self.n
        coef = (0.9, -0.6, 0.45, -0.35, 0.3, -0.25)
        return sum(cf * np.sin((k + 1) * np.pi * sm) for k, cf in enumerate(coef))

    def _neg_curvature(self, hd, c, s, v0, iters: int = 5):
        """Inverse iteration with the reduced Hessian (shift 0) through the tridiagonal KKT
        solve: returns a tangent direction v (max |v| = 1) and its curvature v^T H v."""
        h = self.h
        ax, ay = -h * s, h * c
        v = v0
        B = np.empty((self.n, 3))
        B[:, 1] = ax
        B[:, 2] = ay
        for _ in range(iters):
            B[:, 0] = v
            _, _, _, X, info = _dgtsv(self.ko, hd, self.ko, B)
            if info != 0:
                return v, 0.0
            S = np.array([[ax @ X[:, 1], ax @ X[:, 2]], [ay @ X[:, 1], ay @ X[:, 2]]])
            try:
                z = np.linalg.solve(S, np.array([ax @ X[:, 0], ay @ X[:, 0]]))
            except np.linalg.LinAlgError:
                return v, 0.0
            v = X[:, 0] - X[:, 1] * z[0] - X[:, 2] * z[1]
            nv = float(np.max(np.abs(v)))
            if not np.isfinite(nv) or nv == 0.0:
                return v0, 0.0
            v = v / nv
        Hv = hd * v
        Hv[:-1] += self.ko * v[1:]
        Hv[1:] += self.ko * v[:-1]
        return v, float(v @ Hv)

    def _guesses(self, a0, a1, dx, dy):
        """A few smooth angle profiles roughly meeting the end position (cold start)."""
        n = self.n
        sm = (np.arange(n) + 0.5) / n
        base = a0 + (a1 - a0) * sm
        modes = np.stack([np.sin(k * np.pi * sm) for k in (1, 2, 3)])  # (3, n)
        weights = np.array([1.0, 4.0, 9.0])
        out = []
        for b0 in ([0, 1, 0], [0, -1, 0], [1, 0, 0], [-1, 0, 0]):
            b = np.array(b0, dtype=float)
            for _ in range(30):
                th = base + b @ modes
                c, s = np.cos(th), np.sin(th)
                r = np.array([c.mean() - dx, s.mean() - dy])
                if np.hypot(*r) < 1e-10:
                    break
                Jm = np.stack([-(s * modes).mean(axis=1), (c * modes).mean(axis=1)])  # (2, 3)
                Wi = np.diag(1.0 / weights)
                M = Jm @ Wi @ Jm.T
                try:
                    db = -Wi @ Jm.T @ np.linalg.solve(M, r)
                except np.linalg.LinAlgError:
                    break
                nb = np.max(np.abs(db))
                if nb > 1.0:
                    db /= nb
                b = b + db
            out.append(base + b @ modes)
        return out

    def solve(self, ends, theta_init=None, mu_init=None, max_ratio: float = 1.0) -> RodSolution:
        """Stable equilibrium for ``ends = ((x0, y0, a0), (x1, y1, a1))`` (metres, radians).

        With ``theta_init`` (the previous solution) the solve is warm-started and follows the
        branch; without it, a cold start picks the lowest-energy minimum found from a few
        smooth guesses. Raises InfeasibleCommandError if the ends are more than
        ``max_ratio * L`` apart, SolverError if no stable equilibrium is found.
        """
        check_reachable(ends, self.length_m, max_ratio)
        a0, a1, dx, dy = self._bc(ends)
        if abs(np.hypot(dx, dy) - 1.0) < 1e-9:
            raise InfeasibleCommandError(
                f"rod ends {np.hypot(dx, dy) * self.length_m:.4g} m apart on a "
                f"{self.length_m:.4g} m rod: no slack to bend"
            )
        p0 = ends[0][:2]
        if theta_init is not None:
            theta_init = np.asarray(theta_init, dtype=float)
            mu0 = np.zeros(2) if mu_init is None else mu_init
            res = self._newton(theta_init, mu0, a0, a1, dx, dy)
            if res is not None and res[3]:
                theta, mu, it, _ = res
                return self._pack(theta, mu, p0, a0, a1, it, "newton", True)
            # unstable or failed: go downhill from the previous shape (snap-through)
            try:
                theta, mu, it = self._descend(theta_init, a0, a1, dx, dy, None)
                method = "descent"
            except SolverError:
                # stalled in the flat bottleneck past a fold: take the lowest-energy minimum
                # found from fresh smooth guesses and from the previous shape
                theta, mu, it = self._cold(a0, a1, dx, dy, extra=[theta_init])
                method = "descent"
            sol = self._pack(theta, mu, p0, a0, a1, it, method, True)
            sol.info["jump_rad"] = float(np.max(np.abs(theta - theta_init)))
            return sol
        theta, mu, it = self._cold(a0, a1, dx, dy)
        return self._pack(theta, mu, p0, a0, a1, it, "cold", True)

    def _cold(self, a0, a1, dx, dy, extra=()):
        best = None
        errors = []
        guesses = self._guesses(a0, a1, dx, dy)
        for t in extra:
            guesses += [t + 1e-2 * self._pert(), t - 1e-2 * self._pert()]
        for guess in guesses:
            try:
                theta, mu, it = self._descend(guess, a0, a1, dx, dy, None)
            except SolverError as exc:
                errors.append(str(exc))
                continue
            e = self.energy(theta, a0, a1)
            if best is None or e < best[0] - 1e-12:
                best = (e, theta, mu, it)
        if best is None:
            raise SolverError(f"rod equilibrium: cold start failed ({'; '.join(errors)})")
        _, theta, mu, it = best
        return theta, mu, it

    def _pack(self, theta, mu, p0, a0, a1, it, method, stable):
        return RodSolution(
            theta=theta,
            mu=mu,
            points=self.points(theta, p0),
            energy_J=self.energy(theta, a0, a1) * self.energy_scale_J,
            stable=stable,
            iterations=it,
            method=method,
        )

    def stationary_newton(self, ends, theta_init, mu_init=None):
        """Plain Newton from ``theta_init`` without any stability fallback.

        Returns ``(theta, mu, stable)`` of whatever stationary point it reaches (possibly an
        unstable one), or raises SolverError. For tests and diagnostics.
        """
        a0, a1, dx, dy = self._bc(ends)
        res = self._newton(
            np.asarray(theta_init, float), np.zeros(2) if mu_init is None else mu_init,
            a0, a1, dx, dy,
        )
        if res is None:
            raise SolverError("Newton did not converge")
        theta, mu, _, stable = res
        return theta, mu, stable
