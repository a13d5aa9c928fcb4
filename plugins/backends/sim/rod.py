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

Many shapes at once
-------------------
``solve_batch(ends (B, 2, 3), theta_init (B, n), mu_init (B, 2))`` is the warm-started
``solve`` for B independent shapes (B quasi-static paths, e.g. the walks of the ``generate``
task): the Newton iteration runs for all of them together, the B tridiagonal Hessians being
the blocks of one block-diagonal tridiagonal matrix that a single LAPACK ``dgtsv`` call
factorises and solves (no coupling between blocks, so partial pivoting never mixes two
shapes); the inertia test reads the LU pivots where LAPACK made no row interchange and runs
the LDL^T recurrence, vectorised across shapes, where it did. A shape whose Newton step
fails or lands on an unstable stationary point goes to the scalar solver's own fallback
(downhill, snap-through), exactly as in ``solve``. One difference from ``_newton``: a shape
also counts as converged when quadratic convergence predicts the next step below tol / 10
(saving the last, sub-tolerance iteration), so the two agree to the solver tolerance, not
bit for bit.

Snap-throughs are sensitive to round-off: from a warm start that differs by 1e-14 rad, the
descent past a fold can land on another stable branch (where the curvature along the escape
direction vanishes, round-off picks the side). This holds for the scalar solver alone, so a
long path after a snap-through is reproducible bit for bit only with the same arithmetic;
every shape is a stable equilibrium of its ends either way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.linalg import lapack

from rodexp.interfaces import InfeasibleCommandError, SolverError

__all__ = [
    "RodModel",
    "RodSolution",
    "RodBatchSolution",
    "stiffness_profile",
    "check_reachable",
]

_dgtsv = lapack.dgtsv
_dgttrf = lapack.dgttrf
_dgttrs = lapack.dgttrs
_dpttrf = lapack.dpttrf

# -- the solvers' constants -------------------------------------------------------------------
# Angles in rad, the end-constraint residual c in m, energies in J; "shift" is the inertia
# correction delta of H + delta K (K the bending Hessian), relative to K.

# Newton (warm start), scalar and batched
# near convergence below this step: each step is polished by iterative refinement, and the
# batch tests for quadratic convergence
NEWTON_NEAR_RAD = 1e-5
NEWTON_MAX_STEP_RAD = 1.0  # a longer step means the warm start is lost: go downhill instead

# Downhill SQP (_descend): inertia correction
SHIFT_MAX_TRIES = 40  # shifts tried per iteration before the solve is declared failed
SHIFT_FIRST = 1e-4  # the first shift when the previous iteration needed none
SHIFT_MEMORY = 0.33  # else start from this fraction of the previous iteration's shift
SHIFT_GROWTH = 8.0  # the shift grows by this factor until the KKT inertia is (n, 2)
# convergence: on the constraint (|c| below this, m) and a short step or a small KKT residual
ON_CONSTRAINT_M = 1e-10
# exact penalty merit E + nu |c|: nu >= NU_FACTOR |mu| + NU_MARGIN keeps the SQP step a
# descent direction of the merit (nu must exceed the multipliers' norm)
NU_FACTOR = 2.0
NU_MARGIN = 1e-3
# negative curvature: the inverse iteration starts from the step d plus this much of the
# smooth perturbation (so that it is never orthogonal to the wanted mode)
NEG_CURV_START_PERT = 1e-3
# the curvilinear step theta + alpha^2 d + alpha v uses v scaled to max |v| = V_SCALE; its
# curvature kappa = v^T H v scales with the square, KAPPA_SCALE = V_SCALE ** 2
V_SCALE = 0.3
KAPPA_SCALE = 0.09
# saddles and failed line searches: up to MAX_ESCAPES escapes, each a perturbation of this size
MAX_ESCAPES = 10
ESCAPE_PERT_RAD = 1e-3
# line search: a plain step changes no angle by more than MAX_ANGLE_STEP_RAD (alpha capped);
# Armijo's sufficient decrease ARMIJO_C; alpha halves down to ALPHA_MIN
MAX_ANGLE_STEP_RAD = 0.5
ARMIJO_C = 1e-4
BACKTRACK = 0.5
ALPHA_MIN = 1e-8
# a predicted decrease below ROUNDOFF_REL x (1 + |merit|) is below round-off: the merit
# cannot judge the step (a plain Newton step near a minimum, or a nearly neutral mode)
ROUNDOFF_REL = 1e-11
# a rejected full step shorter than this is taken anyway (Maratos effect near a minimum)
MARATOS_STEP_RAD = 1e-4


def is_strict_minimum(neg: Any, pos: Any) -> Any:
    """The second-order test of an equilibrium, from the inertia of its KKT matrix
    ``[[H, A^T], [A, 0]]``: a strict local minimum on the end constraint iff the inertia is
    (n, 2), i.e. the negative pivots of H (``neg``) and the positive eigenvalues of the
    2 x 2 Schur complement A H^-1 A^T (``pos``) add up to 2, neither being -1 (numerically
    ambiguous: H or the Schur complement nearly singular, e.g. at a fold). ``neg`` and
    ``pos`` are ints (a bool is returned) or arrays of them (a bool array, the batch)."""
    return (neg >= 0) & (pos >= 0) & (neg + pos == 2)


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

    def copy(self) -> RodSolution:
        """A copy that shares no array or dict with this one."""
        return replace(self, theta=self.theta.copy(), mu=self.mu.copy(),
                       points=self.points.copy(), info=dict(self.info))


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
        return bool(is_strict_minimum(neg, self._pos_eigs_2x2(S)))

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
            if not near and dmax < NEWTON_NEAR_RAD:
                near = True  # from now on polish each step (accuracy near convergence)
            if not np.isfinite(dmax) or dmax > NEWTON_MAX_STEP_RAD:
                return None
            theta += d
            if dmax < self.tol:
                stable = bool(is_strict_minimum(self._neg_pivots(hd), self._pos_eigs_2x2(S)))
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
        """Downhill SQP with inertia correction; returns (theta, mu, iterations).

        Each iteration: least-squares multipliers, the KKT step with the smallest shift
        delta (:meth:`_shift_step`) that gives the KKT matrix the inertia of a minimum; done
        when unshifted, on the constraint and short (or KKT-stationary). Otherwise a line
        search on the exact penalty merit: along d (Armijo, step capped), or with a shift,
        along the curvilinear path theta + alpha^2 d + alpha v with v a direction of negative
        curvature (a saddle or fold: both senses tried). A line search that fails takes the
        full step where that is safe (:meth:`_fallback_step`) or escapes by a small
        perturbation. The constants are the module's (``SHIFT_*``, ``NU_*``, ...)."""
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
            (d, mu_new, hd, S), delta = self._shift_step(theta, mu, g, cx, cy, c, s, delta_prev)
            delta_prev = delta
            dmax = float(np.max(np.abs(d)))
            cnorm = float(np.hypot(cx, cy))
            if delta == 0.0 and cnorm < ON_CONSTRAINT_M and (
                dmax < self.stall_tol or self._kkt_res(g, s, c, mu_new) < self.res_tol
            ):
                return theta + d, mu_new, it
            nu = max(nu, NU_FACTOR * float(np.hypot(*mu_new)) + NU_MARGIN)
            phi0 = self.energy(theta, a0, a1) + nu * cnorm
            slope = min(float(g @ d) - nu * cnorm, 0.0)
            flat = -slope <= ROUNDOFF_REL * (1.0 + abs(phi0))  # decrease below round-off
            v, kappa = None, 0.0
            if delta > 0.0:
                # the unshifted KKT matrix has the wrong inertia: there is a direction of
                # negative curvature on the constraints' tangent space; follow it downhill
                hd0 = self._hess_diag(c, s, mu)
                v, kappa = self._neg_curvature(hd0, c, s, d + NEG_CURV_START_PERT * self._pert())
                if kappa < 0.0:
                    if g @ v > 0:
                        v = -v
                    v *= V_SCALE
                    kappa *= KAPPA_SCALE
                else:
                    v = None
                    if dmax < self.stall_tol and cnorm < ON_CONSTRAINT_M:
                        escapes += 1
                        if escapes > MAX_ESCAPES:
                            raise SolverError("rod equilibrium: stuck on a saddle")
                        theta = theta + ESCAPE_PERT_RAD * (-1.0) ** escapes * self._pert()
                        continue
            if v is None:
                # cap the step: angles should not jump by more than ~0.5 rad in one go
                alpha = min(1.0, MAX_ANGLE_STEP_RAD / dmax) if dmax > 0 else 1.0
            else:
                alpha = 1.0
            if v is None and delta == 0.0 and flat:
                alpha = 0.0  # a plain Newton step near a minimum: no line search
            trial = self._line_search(theta, d, v, alpha, phi0, slope, kappa, nu,
                                      a0, a1, dx, dy)
            if trial is None:
                trial = self._fallback_step(theta, d, delta, dmax, flat, mu_new,
                                            a0, a1, dx, dy, g, c, s)
            if trial is None:
                if v is not None and escapes < MAX_ESCAPES:
                    escapes += 1
                    theta = self._project(
                        theta + ESCAPE_PERT_RAD * (-1.0) ** escapes * self._pert(), dx, dy
                    )
                    continue
                raise SolverError("rod equilibrium: line search failed")
            theta = trial
        raise SolverError(
            f"rod equilibrium did not converge in {self.max_descent_iter} descent iterations"
        )

    def _shift_step(self, theta, mu, g, cx, cy, c, s, delta_prev):
        """The KKT step of ``H + delta K`` with the smallest tried shift delta >= 0 whose KKT
        matrix has the inertia of a minimum (:func:`is_strict_minimum`): 0 first, then
        ``SHIFT_FIRST`` or ``SHIFT_MEMORY`` x the previous iteration's shift, growing by
        ``SHIFT_GROWTH``, at most ``SHIFT_MAX_TRIES`` tries. Returns ((d, mu_new, hd, S),
        delta); raises SolverError when no shift works."""
        delta = 0.0
        for _ in range(SHIFT_MAX_TRIES):
            step = self._kkt_step(theta, mu, g, cx, cy, c, s, delta)
            if step is not None:
                _, _, hd, S = step
                neg = self._neg_pivots(hd, self.ko * (1.0 + delta) if delta else None)
                if is_strict_minimum(neg, self._pos_eigs_2x2(S)):
                    return step, delta
            delta = max(SHIFT_FIRST, SHIFT_MEMORY * delta_prev) if delta == 0.0 else (
                SHIFT_GROWTH * delta)
        raise SolverError("rod equilibrium: inertia correction failed")

    def _line_search(self, theta, d, v, alpha, phi0, slope, kappa, nu, a0, a1, dx, dy):
        """Backtracking from ``alpha`` (halved by ``BACKTRACK`` down to ``ALPHA_MIN``) on the
        merit E + nu |c| with Armijo's test (``ARMIJO_C``): along ``d`` (``v`` None), or
        along theta + alpha^2 d +/- alpha v (near a fold the energy is cubic along v: both
        senses are tried). Each trial is projected back onto the end constraint. Returns the
        accepted angles, or None."""
        while alpha > ALPHA_MIN:
            if v is None:
                trial = self._project(theta + alpha * d, dx, dy)
                bound = phi0 + ARMIJO_C * alpha * slope
                if self._merit(trial, a0, a1, dx, dy, nu) <= bound:
                    return trial
            else:
                bound = phi0 + ARMIJO_C * alpha * alpha * (slope + 0.5 * kappa)
                for sense in (1.0, -1.0):
                    trial = self._project(theta + alpha * alpha * d + sense * alpha * v, dx, dy)
                    if self._merit(trial, a0, a1, dx, dy, nu) <= bound:
                        return trial
            alpha *= BACKTRACK
        return None

    def _fallback_step(self, theta, d, delta, dmax, flat, mu_new, a0, a1, dx, dy, g, c, s):
        """The step taken when the line search accepts none, or None: with no shift, the
        full step when it is shorter than ``MARATOS_STEP_RAD`` (the Maratos effect near a
        minimum: the merit rises by round-off), or when its decrease is below round-off and
        it lowers the KKT residual (a nearly neutral mode close to a bifurcation: the Newton
        step is long but changes the energy by less than round-off, so the merit cannot
        judge it; :meth:`_flat_step_ok`)."""
        if delta != 0.0:
            return None
        if dmax < MARATOS_STEP_RAD:
            return theta + d
        if flat and self._flat_step_ok(theta, d, mu_new, a0, a1, dx, dy, g, c, s):
            return self._project(theta + d, dx, dy)
        return None

    def _flat_step_ok(self, theta, d, mu_new, a0, a1, dx, dy, g, c, s) -> bool:
        """True when the (projected) full Newton step ``d`` lowers the KKT residual (the
        max-norm of grad E + A^T mu, least-squares multipliers) below its value at
        ``theta``: the acceptance test where the energy's change is below round-off."""
        trial = self._project(theta + d, dx, dy)
        ct, st_, _, _ = self._residual(trial, a0, a1, dx, dy)
        gt = self._grad(trial, ct, a0, a1)
        res_t = self._kkt_res(gt, st_, ct, self._ls_multipliers(gt, ct, st_))
        res_0 = self._kkt_res(g, s, c, self._ls_multipliers(g, c, s))
        return bool(np.isfinite(res_t) and res_t < res_0)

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
            return self._warm_fallback(theta_init, p0, a0, a1, dx, dy)
        theta, mu, it = self._cold(a0, a1, dx, dy)
        return self._pack(theta, mu, p0, a0, a1, it, "cold", True)

    def _warm_fallback(self, theta_init, p0, a0, a1, dx, dy) -> RodSolution:
        """What a warm-started :meth:`solve` does when Newton fails or lands on an unstable
        stationary point: go downhill from the previous shape (a snap-through)."""
        try:
            theta, mu, it = self._descend(theta_init, a0, a1, dx, dy, None)
        except SolverError:
            # stalled in the flat bottleneck past a fold: take the lowest-energy minimum
            # found from fresh smooth guesses and from the previous shape
            theta, mu, it = self._cold(a0, a1, dx, dy, extra=[theta_init])
        sol = self._pack(theta, mu, p0, a0, a1, it, "descent", True)
        sol.info["jump_rad"] = float(np.max(np.abs(theta - theta_init)))
        return sol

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

    # ------------------------------------------------------------------ batched solver
    def solve_batch(
        self, ends, theta_init, mu_init=None, max_ratio: float = 1.0
    ) -> RodBatchSolution:
        """Warm-started stable equilibria of ``B`` independent shapes at once.

        ``ends``: (B, 2, 3) end poses ((x0, y0, a0), (x1, y1, a1)) per shape (metres,
        radians); ``theta_init``: (B, n) previous solutions (each shape's own branch);
        ``mu_init``: (B, 2) their multipliers (None: zeros).

        Shape ``b`` gets what ``solve(ends[b], theta_init[b], mu_init[b], max_ratio)`` gives,
        to solver tolerance: the same warm-started Newton iteration, run for all shapes
        together (:meth:`_newton_batch`: one block-tridiagonal LAPACK factorisation for the
        whole batch per iteration), the same stability test (KKT inertia), and for every
        shape whose batched Newton fails or lands on an unstable stationary point the scalar
        :meth:`solve` itself (its downhill fallback: snap-throughs, folds). Raises
        InfeasibleCommandError naming the first shape whose ends are out of reach, as
        :meth:`solve` would for it.
        """
        E = np.asarray(ends, dtype=float)
        if E.ndim != 3 or E.shape[1:] != (2, 3):
            raise ValueError(f"ends must have shape (B, 2, 3), got {E.shape}")
        B = E.shape[0]
        T0 = np.asarray(theta_init, dtype=float)
        if T0.shape != (B, self.n):
            raise ValueError(f"theta_init must have shape (B, n) = ({B}, {self.n}), got "
                             f"{T0.shape}")
        M0 = np.zeros((B, 2)) if mu_init is None else np.asarray(mu_init, dtype=float)
        if M0.shape != (B, 2):
            raise ValueError(f"mu_init must have shape (B, 2) = ({B}, 2), got {M0.shape}")
        L = self.length_m
        a0, a1 = E[:, 0, 2], E[:, 1, 2]
        dx, dy = (E[:, 1, 0] - E[:, 0, 0]) / L, (E[:, 1, 1] - E[:, 0, 1]) / L
        dist = np.hypot(dx, dy)
        bad = ~np.isfinite(dist) | (dist * L > max_ratio * L) | (np.abs(dist - 1.0) < 1e-9)
        if np.any(bad):
            b = int(np.flatnonzero(bad)[0])
            e = E[b]
            try:
                self.solve(((*e[0],), (*e[1],)), T0[b], M0[b], max_ratio)  # raises its error
            except InfeasibleCommandError as exc:
                raise InfeasibleCommandError(f"shape {b} of {B}: {exc}") from None
            raise InfeasibleCommandError(f"shape {b} of {B}: rod ends {e.tolist()} are not "
                                         "finite")
        theta, mu, iters, ok = self._newton_batch(T0, M0, a0, a1, dx, dy)
        method = np.full(B, "newton", dtype=object)
        jump = np.zeros(B)
        fallback = np.flatnonzero(~ok)
        for b in fallback:
            # the scalar solve's own fallback (its Newton step is the one that just failed)
            sol = self._warm_fallback(T0[b], E[b, 0, :2], a0[b], a1[b], dx[b], dy[b])
            theta[b], mu[b], iters[b] = sol.theta, sol.mu, sol.iterations
            method[b] = sol.method
            jump[b] = sol.info.get("jump_rad", 0.0)
        pts = self.points_batch(theta, E[:, 0, :2])
        return RodBatchSolution(
            theta=theta, mu=mu, points=pts,
            energy_J=self.energy_batch(theta, a0, a1) * self.energy_scale_J,
            iterations=iters, method=method, fallback=~ok, jump_rad=jump,
        )

    def points_batch(self, theta: np.ndarray, p0: np.ndarray) -> np.ndarray:
        """(B, N, 2) centerlines in metres from angles (B, n) and end-0 positions (B, 2)."""
        B = theta.shape[0]
        step = self.length_m * self.h
        pts = np.empty((B, self.n_points, 2))
        pts[:, 0] = p0
        pts[:, 1:, 0] = p0[:, :1] + step * np.cumsum(np.cos(theta), axis=1)
        pts[:, 1:, 1] = p0[:, 1:] + step * np.cumsum(np.sin(theta), axis=1)
        return pts

    def energy_batch(self, theta: np.ndarray, a0: np.ndarray, a1: np.ndarray) -> np.ndarray:
        """(B,) dimensionless energies of angles (B, n), as :meth:`energy` per shape."""
        diff = self._turning(theta, a0, a1)
        e = 0.5 * np.einsum("j,bj,bj->b", self.w, diff, diff)
        if self.gamma:
            e += np.sin(theta) @ self.gw
        return e

    def _turning(self, theta, a0, a1):
        """(B, n + 1) turning angles theta_{j+1} - theta_j with the clamped ends."""
        diff = np.empty((theta.shape[0], self.n + 1))
        diff[:, 0] = theta[:, 0] - a0
        np.subtract(theta[:, 1:], theta[:, :-1], out=diff[:, 1:-1])
        diff[:, -1] = a1 - theta[:, -1]
        return diff

    def _ko_blocks(self, k: int) -> np.ndarray:
        """Off-diagonal of the block-diagonal tridiagonal matrix of k independent shapes
        (each block's off-diagonal ``ko``, zero between blocks), length k n - 1."""
        cache = getattr(self, "_ko_cache", None)
        if cache is None or cache.size < k * self.n - 1:
            cache = np.tile(np.append(self.ko, 0.0), max(k, 64))
            self._ko_cache = cache
        return cache[: k * self.n - 1]

    def _newton_batch(self, theta, mu, a0, a1, dx, dy):
        """Plain Newton (:meth:`_newton`) for B shapes at once.

        The B tridiagonal Hessians form one block-diagonal tridiagonal matrix (zero coupling
        between blocks), so one LAPACK ``dgtsv`` call (LU with partial pivoting) factorises
        and solves all of them; pivoting never crosses a block boundary (the coupling there
        is 0), so each block's factor and solution are its own. Every other operation is a
        NumPy expression over the (B, n) arrays; shapes leave the active set as they
        converge or fail. The convergence test, the step cap, the iterative refinement near
        convergence and the stability test are those of :meth:`_newton`. Returns
        ``(theta (B, n), mu (B, 2), iterations (B,), ok (B,))``: ``ok`` is True where Newton
        converged to a stable equilibrium, the shapes for which :meth:`solve` returns
        ``method="newton"``.
        """
        theta = np.array(theta, dtype=float)
        mu = np.array(mu, dtype=float)
        B, n = theta.shape
        h = self.h
        iters = np.zeros(B, dtype=int)
        ok = np.zeros(B, dtype=bool)
        near = np.zeros(B, dtype=bool)
        dprev = np.full(B, np.inf)  # the previous step's max |d|
        active = np.arange(B)
        done = []
        for it in range(1, self.max_newton_iter + 1):
            if active.size == 0:
                break
            th, m = theta[active], mu[active]
            k = active.size
            c, s = np.cos(th), np.sin(th)
            cx = h * c.sum(axis=1) - dx[active]
            cy = h * s.sum(axis=1) - dy[active]
            wd = self.w * self._turning(th, a0[active], a1[active])
            g = wd[:, :-1] - wd[:, 1:]
            if self.gamma:
                g += self.gw * c
            hd = self.kd - (m[:, :1] * h) * c - (m[:, 1:] * h) * s
            if self.gamma:
                hd -= self.gw * s
            ax, ay = -h * s, h * c
            rhs = np.empty((k * n, 3), order="F")
            rhs[:, 0] = g.ravel()
            rhs[:, 1] = ax.ravel()
            rhs[:, 2] = ay.ravel()
            U, X, good = self._block_solve(hd, rhs)
            AXx = (ax[:, None, :] @ X)[:, 0]  # (k, 3): A H^-1 [g, A^T], first row
            AXy = (ay[:, None, :] @ X)[:, 0]
            s00, s01, s10, s11 = AXx[:, 1], AXx[:, 2], AXy[:, 1], AXy[:, 2]
            with np.errstate(all="ignore"):
                det = s00 * s11 - s01 * s10
                r0, r1 = cx - AXx[:, 0], cy - AXy[:, 0]
                m0 = (s11 * r0 - s01 * r1) / det
                m1 = (s00 * r1 - s10 * r0) / det
                d = -X[:, :, 0] - X[:, :, 1] * m0[:, None] - X[:, :, 2] * m1[:, None]
            # a singular block (exact zero pivot, or a vanishing Schur complement) is a
            # failed step for that shape, as in _kkt_step
            good &= np.isfinite(det) & (np.abs(det) >= 1e-300)
            refine = near[active] & good
            if refine.any():
                self._refine_batch(d, m0, m1, hd, ax, ay, g, cx, cy, X,
                                   s00, s01, s10, s11, det, refine)
            with np.errstate(invalid="ignore"):
                dmax = np.abs(d).max(axis=1)
            dmax[~good | ~np.isfinite(dmax)] = np.inf
            near[active] |= dmax < NEWTON_NEAR_RAD
            fail = ~(dmax <= NEWTON_MAX_STEP_RAD)
            upd = ~fail
            theta[active[upd]] += d[upd]
            mu[active[upd], 0] = m0[upd]
            mu[active[upd], 1] = m1[upd]
            # converged: this step is below tol (as _newton), or quadratic convergence
            # (the step shrank at least tenfold to below 1e-5) predicts the next one,
            # |d_k|^3 / |d_{k-1}|^2, below tol / 10: that step is then not computed (it would
            # move theta by less than the tolerance), which saves one iteration in four
            with np.errstate(all="ignore"):
                pred = dmax**3 / dprev[active] ** 2
            quad = (dmax < NEWTON_NEAR_RAD) & (dmax < 0.1 * dprev[active]) & (pred < 0.1 * self.tol)
            conv = upd & ((dmax < self.tol) | quad)
            dprev[active] = dmax
            if conv.any():
                # the stability test of the converged shapes (at the last linearisation, as
                # in _newton) runs once for all of them after the loop
                ci = np.flatnonzero(conv)
                done.append((active[ci], hd[ci], U[ci],
                             np.stack([s00[ci], s01[ci], s10[ci], s11[ci]], axis=1)))
                iters[active[ci]] = it
            active = active[~(fail | conv)]
        if done:
            idx, hd, U, S = (np.concatenate(x) for x in zip(*done, strict=True))
            neg = self._neg_pivots_batch(hd, U)
            pos = _pos_eigs_2x2_batch(S[:, 0], S[:, 1], S[:, 2], S[:, 3])
            ok[idx] = is_strict_minimum(neg, pos)
        return theta, mu, iters, ok

    def _block_solve(self, hd: np.ndarray, rhs: np.ndarray):
        """Solve the k tridiagonal systems (hd[b], ko) X_b = rhs_b with one ``dgtsv`` call.

        ``hd``: (k, n) diagonals; ``rhs``: (k n, m), block b in rows b n .. (b + 1) n - 1.
        Returns ``(U (k, n), X (k, n, m), ok (k,))``: U the diagonal of each block's LU
        factor (partial pivoting); ok False for a block that is exactly singular (its U
        and X are NaN). ``dgtsv`` stops at an exact zero pivot, so such a block is taken
        out and the others are solved again. A non-finite X (overflow) is left to the
        caller's finiteness tests."""
        k, n = hd.shape
        m = rhs.shape[1]
        ko = self._ko_blocks(k)
        _, dd, _, x, info = _dgtsv(ko, hd.ravel(), ko, rhs)
        if info <= 0:
            return dd.reshape(k, n), x.reshape(k, n, m), np.ones(k, dtype=bool)
        ok = np.ones(k, dtype=bool)
        U = np.full((k, n), np.nan)
        X = np.full((k, n, m), np.nan)
        keep = np.arange(k)
        blocks = rhs.reshape(k, n, m)
        while info > 0:
            ok[keep[(info - 1) // n]] = False
            keep = np.delete(keep, (info - 1) // n)
            if keep.size == 0:
                break
            ko = self._ko_blocks(keep.size)
            _, dd, _, x, info = _dgtsv(ko, hd[keep].ravel(), ko,
                                       np.asfortranarray(blocks[keep].reshape(-1, m)))
        if keep.size:
            U[keep] = dd.reshape(keep.size, n)
            X[keep] = x.reshape(keep.size, n, m)
        return U, X, ok

    def _refine_batch(self, d, m0, m1, hd, ax, ay, g, cx, cy, X, s00, s01, s10, s11, det,
                      which):
        """Iterative refinement of the KKT steps of the shapes in ``which`` (in place), as
        ``_kkt_step(..., refine=True)`` does for one shape."""
        k, n = d.shape
        tol1 = 1e-11 * (1.0 + np.abs(g).max(axis=1))
        todo = which.copy()
        for _ in range(3):
            t = np.flatnonzero(todo)
            if t.size == 0:
                break
            dt = d[t]
            Hd = hd[t] * dt
            Hd[:, :-1] += self.ko * dt[:, 1:]
            Hd[:, 1:] += self.ko * dt[:, :-1]
            axt, ayt = ax[t], ay[t]
            res1 = -(g[t] + Hd + axt * m0[t, None] + ayt * m1[t, None])
            e0 = -(cx[t] + np.einsum("kn,kn->k", axt, dt))
            e1 = -(cy[t] + np.einsum("kn,kn->k", ayt, dt))
            small = ((np.abs(res1).max(axis=1) <= tol1[t])
                     & (np.maximum(np.abs(e0), np.abs(e1)) <= 1e-14))
            todo[t[small]] = False
            keep = ~small
            t, res1, e0, e1 = t[keep], res1[keep], e0[keep], e1[keep]
            if t.size == 0:
                break
            _, Y, fine = self._block_solve(hd[t], res1.reshape(-1, 1))
            if not fine.all():
                break  # as _kkt_step: a failed refinement solve keeps the step as it is
            Y = Y[:, :, 0]
            q0 = np.einsum("kn,kn->k", ax[t], Y) - e0
            q1 = np.einsum("kn,kn->k", ay[t], Y) - e1
            dm0 = (s11[t] * q0 - s01[t] * q1) / det[t]
            dm1 = (s00[t] * q1 - s10[t] * q0) / det[t]
            d[t] += Y - X[t, :, 1] * dm0[:, None] - X[t, :, 2] * dm1[:, None]
            m0[t] += dm0
            m1[t] += dm1

    def _neg_pivots_batch(self, hd, U) -> np.ndarray:
        """(k,) negative eigenvalues of each tridiagonal (hd[b], ko), -1 where singular:
        :meth:`_neg_pivots` per shape.

        ``U`` (k, n) is the diagonal of each block's LU factor with partial pivoting. Where
        every row of a block has ``|U_ii| > |ko_i|``, LAPACK made no row interchange in it
        (an interchange puts the off-diagonal element itself on the diagonal), so U is the
        D of LDL^T and the count is read off its signs (Sylvester); the other blocks run
        the LDL^T recurrence, vectorised over those blocks."""
        k, n = hd.shape
        nopiv = (np.abs(U[:, :-1]) > np.abs(self.ko)).all(axis=1)
        out = np.where((U == 0.0).any(axis=1), -1, (U < 0.0).sum(axis=1))
        rest = np.flatnonzero(~nopiv)
        if rest.size:
            D = hd[rest].T.copy()  # (n, r): row i becomes the i-th pivot of every block
            e2 = self.ko * self.ko
            with np.errstate(all="ignore"):
                for i in range(1, n):
                    np.subtract(D[i], e2[i - 1] / D[i - 1], out=D[i])
            out[rest] = np.where((D == 0.0).any(axis=0), -1, (D < 0.0).sum(axis=0))
        return out


def _pos_eigs_2x2_batch(s00, s01, s10, s11) -> np.ndarray:
    """:meth:`RodModel._pos_eigs_2x2` for arrays of 2 x 2 matrices (k,) each entry."""
    det = s00 * s11 - 0.25 * (s01 + s10) ** 2
    tr = s00 + s11
    amb = np.abs(det) <= 1e-12 * (np.abs(s00) + np.abs(s11)) ** 2
    out = np.where(det < 0, 1, np.where(tr > 0, 2, 0))
    return np.where(amb, -1, out)


@dataclass
class RodBatchSolution:
    """Equilibria of B shapes from :meth:`RodModel.solve_batch`.

    ``theta`` (B, n), ``mu`` (B, 2) dimensionless; ``points`` (B, N, 2) metres; ``energy_J``
    (B,); ``iterations`` (B,); ``method`` (B,) "newton" or the scalar fallback's method;
    ``fallback`` (B,) True where the scalar solver was used; ``jump_rad`` (B,) the largest
    angle change of a fallback solve (0 for Newton), as ``RodSolution.info["jump_rad"]``.
    """

    theta: np.ndarray
    mu: np.ndarray
    points: np.ndarray
    energy_J: np.ndarray
    iterations: np.ndarray
    method: np.ndarray
    fallback: np.ndarray
    jump_rad: np.ndarray
