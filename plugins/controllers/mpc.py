"""Model-predictive velocity controller of the paper (Sec. 3.4, eq. 32-34), and a damped
pseudo-inverse servo for comparison.

The cost (eq. 32), with beta = exp(-rho), 0 < alpha <= 1 and Q symmetric positive definite::

    sum_{w=0..H} alpha^w ||(1 - beta^w) e - w J u||^2 + u^T Q u

Setting its gradient (eq. 33) to zero gives the linear system

    (A J^T J + Q) u = B J^T e,   A = sum_w w^2 alpha^w,   B = sum_w w alpha^w (1 - beta^w)

``form`` selects how it is computed:

- ``discrete`` (default): the sums above and a direct solve. This is the exact minimiser of
  eq. 32, defined for every alpha in (0, 1] and every J, since A J^T J + Q > 0.
- ``integral``: the paper's replacement of the sums by integrals from 0 to H (eq. 34's a and
  b - c are a = int w^2 alpha^w dw and b - c = int w alpha^w (1 - beta^w) dw over [0, H],
  the integrals of the sums A and B),
  with the limits a = H^3/3, b = H^2/2 at alpha = 1 where eq. 34 divides by ln(alpha) = 0,
  and a direct solve.
- ``paper``: eq. 34 literally, u = (a J + J^{T+} Q)^+ (b - c) e with pseudo-inverses and
  the integral coefficients (alpha = 1 handled by the same limits). Kept for side-by-side
  comparison; for a full-column-rank J it equals ``integral``.

Limits (``constraints``):

- ``qp`` (default): the backend's workspace box, angle range and end-distance (stretch)
  limit, linearised at the current pose (:class:`~rodexp.interfaces.StepConstraints`), are
  inequality constraints of the same cost: each step solves the small QP
  ``min 1/2 u^T (A J^T J + Q) u - B e^T J u`` s.t. the limits (quadprog by default,
  ``solver`` names any other that qpsolvers knows). The per-step limits (the paper's
  saturation, 1 cm and 0.1 rad) are *not* constraints of the QP: its solution is scaled
  down to them with its direction kept, as the loop's saturation does for every controller.
  Measured on the dual-arm layout, putting the per-step box into the QP made the servo worse
  (0.47 against 0.63 success on 30 targets): far from the target the box-constrained
  minimiser of a linear model sits on a corner of the box, every DOF at its limit, and the
  linear model does not hold over such steps; the scaled Gauss-Newton direction does. The
  end distance is not linear in u: it enters as its tangent line at the current pose, and
  where the scaled step curves past the limit the QP is solved again with a row that holds
  for steps that long (``rodexp.qp.solve_within``, which also handles a pose already within
  one step of a limit); every limit holds exactly for the step returned, for any step
  limit (also 1 m steps that never bind). When the limits leave no feasible step (or the
  solver fails), the unconstrained step is projected onto them.
  ``warm_start`` (default false; ``controller.warm_start=true``): each QP first tries the
  limits that were active at the same round of the previous command (an
  :class:`~rodexp.qp.ActiveSet` kept by the controller as ``active_``, none at the start)
  and accepts that solution only when the KKT conditions prove it the QP's unique
  minimiser (``rodexp.qp._active_set_solve`` gives the conditions); otherwise ``solver``
  solves it. The commands are the solver's up to rounding (about 1e-15 relative; up to
  cond(lhs) eps, 1e-8 seen at cond 1e10, where J^T J is nearly rank-deficient), not
  bit-identical, so a long servo run can drift apart as it does under a one-ulp change of
  the input. Measured on recorded loop streams (issue 17; CPU medians, load 1.3-1.5,
  quadprog alone -> warm start): the single-arm Table 2 loop 80-93 -> 63-76 us per
  constrained command (every QP solved by the guess), the dual-arm loop 87-90 -> 87-94 us
  (92 % solved by it, a worse p90); on bench_loop's independent random commands at q = 6
  it costs 10-15 % more (the guess, a few NumPy calls per active row, is refused on a third
  to a half of the calls there and costs about as much as quadprog). Hence off by
  default: the default path gives the solver's commands bit for bit.
- ``none``: the paper's unconstrained closed form below; the loop saturates and the backend
  clips (or refuses) what leaves its feasible set. This is the paper's variant, kept for
  side-by-side tables (``controller.constraints=none``).

Without a backend that states its limits (``step_constraints``) both are the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import lapack as _lapack

from rodexp.interfaces import Plugin, StepConstraints
from rodexp.qp import ActiveSet, project, solve_within

FORMS = ("discrete", "integral", "paper")
CONSTRAINTS = ("qp", "none")


def mpc_coefficients(H: float, alpha: float, rho: float, form: str = "discrete") -> tuple:
    """Return (A, B): the weights of J^T J and J^T e in the stationarity condition.

    discrete: A = sum_{w=0}^{H} w^2 alpha^w, B = sum_{w=0}^{H} w alpha^w (1 - beta^w).
    integral/paper: A = a, B = b - c of eq. 34 (integrals over [0, H]).
    """
    if not (0.0 < alpha <= 1.0):
        raise ValueError(f"alpha must be in (0, 1], got {alpha}")
    if rho <= 0:
        raise ValueError(f"rho must be > 0, got {rho}")
    if H <= 0:
        raise ValueError(f"H must be > 0, got {H}")
    beta = np.exp(-rho)
    if form == "discrete":
        w = np.arange(0, int(round(H)) + 1, dtype=float)
        aw = alpha**w
        return float(np.sum(w**2 * aw)), float(np.sum(w * aw * (1.0 - beta**w)))
    if form in ("integral", "paper"):
        return _int_w2(H, alpha), _int_w(H, alpha) - _int_w(H, alpha * beta)
    raise ValueError(f"form {form!r} not in {FORMS}")


def _int_wn(H: float, x: float, n: int) -> float:
    """int_0^H w^n x^w dw, accurate for every x in (0, 1].

    Near x = 1 the closed forms of eq. 34 cancel catastrophically (they divide by powers of
    ln x), so for |H ln x| < 0.5 the integral is summed as the series
    sum_k (ln x)^k H^(n+k+1) / (k! (n+k+1)), whose terms fall faster than 0.5^k / k!.
    """
    lx = float(np.log(x))
    if abs(H * lx) < 0.5:
        total, term = 0.0, 1.0  # term = (ln x)^k / k!
        for k in range(40):
            total += term * H ** (n + k + 1) / (n + k + 1)
            term *= lx / (k + 1)
        return total
    xH = x**H
    b = (H * xH * lx - xH + 1.0) / lx**2  # eq. 34's b (and c with x = alpha beta)
    if n == 1:
        return float(b)
    if n == 2:
        return float((H**2 * xH - 2.0 * b) / lx)  # eq. 34's a
    raise ValueError(f"n must be 1 or 2, got {n}")


def _int_w(H: float, x: float) -> float:
    """int_0^H w x^w dw = (H x^H ln x - x^H + 1) / ln^2 x (eq. 34's b, c); H^2/2 at x = 1."""
    return _int_wn(H, x, 1)


def _int_w2(H: float, x: float) -> float:
    """int_0^H w^2 x^w dw = (H^2 x^H - 2 b) / ln x (eq. 34's a); H^3/3 at x = 1."""
    return _int_wn(H, x, 2)


def _check(s, s_star, J):
    s = np.asarray(s, dtype=float).reshape(-1)
    s_star = np.asarray(s_star, dtype=float).reshape(-1)
    J = np.asarray(J, dtype=float)
    _check_shapes(s, s_star, J)
    # a finite sum means finite entries (inf and NaN propagate); test one by one otherwise
    finite = math.isfinite(float(J.sum()) + float(s.sum()) + float(s_star.sum()))
    if not finite:
        _check_finite(s, s_star, J)
    return s, s_star, J


def _check_shapes(s, s_star, J) -> None:
    if J.ndim != 2 or J.shape[0] != s.shape[0] or s_star.shape != s.shape:
        raise ValueError(
            f"shapes do not match: s {s.shape}, s_star {s_star.shape}, J {J.shape} (need (p, q))"
        )


def _check_finite(s, s_star, J) -> None:
    """Raise ValueError unless every entry is finite (the test one by one)."""
    if not (np.isfinite(J).all() and np.isfinite(s).all() and np.isfinite(s_star).all()):
        raise ValueError("controller input is not finite (NaN or inf in s, s_star or J)")


@dataclass
class MPCConfig:
    """H: prediction horizon (steps). alpha: discount in (0, 1]. rho: rate of the reference
    trajectory s_ref(w) = s* - exp(-rho w) e. Q = q_weight * I, or diag(Q_diag) if given
    (length q). form: discrete | integral | paper; constraints: qp | none; solver: the QP
    solver for constraints=qp; warm_start: try the previous command's active limits first,
    ``solver`` only when they do not give the minimiser (not bit-identical to ``solver``;
    see the module docstring)."""

    H: int = 4
    alpha: float = 1.0
    rho: float = 1.0
    q_weight: float = 1e-4
    Q_diag: list[float] = field(default_factory=list)
    form: str = "discrete"
    constraints: str = "qp"
    solver: str = "quadprog"
    warm_start: bool = False

    def validate(self) -> None:
        if self.form not in FORMS:
            raise ValueError(f"form {self.form!r} not in {FORMS}")
        if self.constraints not in CONSTRAINTS:
            raise ValueError(f"constraints {self.constraints!r} not in {CONSTRAINTS}")
        if self.form == "paper" and self.constraints != "none":
            raise ValueError(
                "form=paper is eq. 34 literally (pseudo-inverses, no limits): use it with "
                "constraints=none, or form=integral for the paper's coefficients with limits"
            )
        from rodexp.qp import SOLVERS

        if self.solver not in SOLVERS:
            raise ValueError(f"solver {self.solver!r} not in {SOLVERS}")
        mpc_coefficients(self.H, self.alpha, self.rho, self.form)
        if self.q_weight <= 0 and not self.Q_diag:
            raise ValueError(f"q_weight must be > 0 (Q positive definite), got {self.q_weight}")
        if any(v <= 0 for v in self.Q_diag):
            raise ValueError(f"Q_diag entries must be > 0 (Q positive definite): {self.Q_diag}")


class MPC(Plugin):
    """The paper's MPC (eq. 32-34): command(s, s*, J) -> u (q,). See the module docstring."""

    Config = MPCConfig
    accepts_constraints = True  # the loop passes the backend's StepConstraints

    def _coefficients(self) -> tuple[float, float]:
        if getattr(self, "coef_", None) is None:
            self.coef_ = mpc_coefficients(self.cfg.H, self.cfg.alpha, self.cfg.rho, self.cfg.form)
        return self.coef_

    def _Q(self, q: int) -> np.ndarray:
        cached = getattr(self, "Q_", None)
        if cached is not None and cached.shape[0] == q:
            return cached
        self.Q_ = self._build_Q(q)
        return self.Q_

    def _build_Q(self, q: int) -> np.ndarray:
        if self.cfg.Q_diag:
            if len(self.cfg.Q_diag) != q:
                raise ValueError(f"Q_diag has {len(self.cfg.Q_diag)} entries, the robot has q={q}")
            return np.diag(np.asarray(self.cfg.Q_diag, dtype=float))
        return self.cfg.q_weight * np.eye(q)

    def command(self, s: np.ndarray, s_star: np.ndarray, J: np.ndarray,
                constraints: StepConstraints | None = None) -> np.ndarray:
        A, B = self.coef_ if getattr(self, "coef_", None) is not None else self._coefficients()
        if self.cfg.form == "paper":
            s, s_star, J = _check(s, s_star, J)
            Q = self._Q(J.shape[1])
            M = A * J + np.linalg.pinv(J.T) @ Q
            return np.linalg.pinv(M) @ (B * (s_star - s))
        s = np.asarray(s, dtype=float).reshape(-1)
        s_star = np.asarray(s_star, dtype=float).reshape(-1)
        J = np.asarray(J, dtype=float)
        _check_shapes(s, s_star, J)
        e = s_star - s
        Q = self._Q(J.shape[1])
        JT = J.T
        # the same products as A * (J^T @ J) + Q and B * (J^T @ e) (.dot: the same BLAS
        # calls, less overhead on these tiny arrays)
        lhs, rhs = A * JT.dot(J) + Q, B * JT.dot(e)
        # finite input gives a finite lhs diagonal (J's column norms) and rhs (a NaN or inf
        # in J or e reaches every entry of J^T e it touches): two sums of squares; one by
        # one only when these are not finite (NaN, inf or overflow)
        if not (math.isfinite(float(np.vdot(J, J)) + float(rhs.dot(rhs))) and rhs.size):
            _check_finite(s, s_star, J)
        if constraints is not None and self.cfg.constraints == "qp":
            return self._constrained(lhs, rhs, constraints)
        return self._solve(lhs, rhs)

    def _constrained(self, lhs: np.ndarray, rhs: np.ndarray,
                     cons: StepConstraints) -> np.ndarray:
        """The QP step within the limits, scaled to the per-step limits
        (:func:`rodexp.qp.solve_within`; see the module docstring)."""
        warm = None
        if self.cfg.warm_start:
            warm = getattr(self, "active_", None)
            if warm is None:
                warm = self.active_ = ActiveSet()
        u = solve_within(lhs, rhs, cons, self.cfg.solver, warm=warm)
        if u is None:  # the limits' rows leave no feasible step, or the solver failed:
            # the unconstrained step, projected onto the limits (the nearest feasible one)
            u = project(self._solve(lhs, rhs), cons)
        return u

    def _solve(self, lhs: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        # LAPACK dgesv directly: the LU solve behind np.linalg.solve without its per-call
        # overhead (about 10 us on a 2 x 2 / 6 x 6 system); info > 0: singular
        _, _, x, info = _lapack.dgesv(lhs, rhs)  # copies: lhs, rhs intact for the fallback
        if info == 0 and math.isfinite(float(x.sum())):
            return x
        # Q > 0 makes lhs positive definite in exact arithmetic; a J whose entries span
        # hundreds of orders of magnitude defeats plain LU (inf, or singular in rounding):
        # solve the system scaled to a unit diagonal, then by least squares
        d = np.sqrt(np.maximum(np.abs(np.diag(lhs)), 1e-300))
        scaled = lhs / np.outer(d, d)
        _, _, y, info = _lapack.dgesv(scaled, rhs / d)
        x = y / d
        if info == 0 and math.isfinite(float(x.sum())):
            return x
        x = np.linalg.lstsq(scaled, rhs / d, rcond=None)[0] / d
        return x if math.isfinite(float(x.sum())) else np.zeros_like(rhs)


@dataclass
class DampedPinvConfig:
    """u = gain * (J^T J + damping^2 I)^{-1} J^T e (damped least squares)."""

    gain: float = 0.5
    damping: float = 1e-3

    def validate(self) -> None:
        if self.gain <= 0:
            raise ValueError(f"gain must be > 0, got {self.gain}")
        if self.damping < 0:
            raise ValueError(f"damping must be >= 0, got {self.damping}")


class DampedPinv(Plugin):
    """Damped pseudo-inverse servo u = lambda J^+ e, the classic visual-servoing law."""

    Config = DampedPinvConfig

    def command(self, s: np.ndarray, s_star: np.ndarray, J: np.ndarray) -> np.ndarray:
        s, s_star, J = _check(s, s_star, J)
        q = J.shape[1]
        lhs = J.T @ J + (self.cfg.damping**2) * np.eye(q)
        return self.cfg.gain * np.linalg.lstsq(lhs, J.T @ (s_star - s), rcond=None)[0]
