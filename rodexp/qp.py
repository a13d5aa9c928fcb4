"""Small dense QPs over the next increment u (q,): what the constrained controller and the
planner's path following solve every step.

    minimise 1/2 u^T P u - c^T u   within the limits of a StepConstraints

with P (q, q) symmetric positive definite. :func:`solve_qp` solves it with the limits as
linear rows (the distance limits as inner approximations, see
:meth:`~rodexp.interfaces.StepConstraints.linear`); :func:`solve_within` is what the loop
and the controller use: the step scaled to the per-step limits with its direction kept, and
every limit checked exactly, tightening the distance rows where the first solve's step
curves past a distance limit. The default solver is quadprog (Goldfarb-Idnani dual active
set, dense; about 15 us at q = 6 with 14 limits), called directly; any other solver that
qpsolvers knows (``clarabel``, ``osqp``, ...) can be named instead.
"""

from __future__ import annotations

import numpy as np

from rodexp.interfaces import StepConstraints

__all__ = ["solve_qp", "solve_within", "project", "SOLVERS"]

SOLVERS = ("quadprog", "clarabel", "osqp", "cvxopt", "daqp", "highs", "piqp", "proxqp")

_EYE: dict[int, np.ndarray] = {}


def _eye(q: int) -> np.ndarray:
    e = _EYE.get(q)
    if e is None:
        e = _EYE[q] = np.eye(q)
    return e


def _quadprog(P, c, lower, upper, A, b) -> np.ndarray | None:
    """quadprog: min 1/2 x^T G x - a^T x  s.t.  C^T x >= b. Its Cholesky factorisation can
    fail on a P that is positive definite but badly scaled (a Jacobian in pixels next to a
    small Q): then the problem is scaled to a unit diagonal and given a small ridge."""
    import quadprog

    q = c.size
    eye = _eye(q)
    Ct = np.concatenate([eye, -eye, -A.T], axis=1)  # C^T x >= b  <=>  the limits
    bb = np.concatenate([lower, -upper, -b])
    try:
        return quadprog.solve_qp(P, c, Ct, bb, 0)[0]
    except ValueError as exc:
        if "positive definite" not in str(exc):
            return None  # no feasible point
    d = np.sqrt(np.maximum(np.diag(P), 1e-300))
    Ps = P / np.outer(d, d)
    Cs = Ct / d[:, None]
    for ridge in (0.0, 1e-12, 1e-9, 1e-6):
        try:
            return quadprog.solve_qp(Ps + ridge * eye, c / d, Cs, bb, 0)[0] / d
        except ValueError as exc:
            if "positive definite" not in str(exc):
                return None
    return None


def solve_qp(P: np.ndarray, c: np.ndarray, cons: StepConstraints, solver: str = "quadprog",
             t: float | None = None, box: np.ndarray | None = None) -> np.ndarray | None:
    """The minimiser u (q,) with the limits as linear rows (distance rows for steps that
    change the distance vector by at most ``t``; None: the largest step within max_step),
    and within ``+-box`` (q,) per DOF if given; None when the rows leave no feasible u (or
    the solver fails)."""
    P = np.asarray(P, dtype=float)
    P = 0.5 * (P + P.T)
    c = np.asarray(c, dtype=float)
    lower, upper = cons.lower, cons.upper
    if box is not None:
        lower, upper = np.maximum(lower, -box), np.minimum(upper, box)
    A, b = cons.linear(t)
    if solver == "quadprog":
        return _quadprog(P, c, lower, upper, A, b)
    import qpsolvers

    if solver not in qpsolvers.available_solvers:
        raise ValueError(
            f"QP solver {solver!r} is not installed; available: "
            f"{', '.join(qpsolvers.available_solvers)}"
        )
    q = c.size
    G = np.vstack([_eye(q), -_eye(q), A])
    h = np.concatenate([upper, -lower, b])
    if solver in ("clarabel", "osqp", "highs", "piqp", "proxqp"):  # sparse interfaces
        from scipy import sparse

        P, G = sparse.csc_matrix(P), sparse.csc_matrix(G)
    x = qpsolvers.solve_qp(P, -c, G, h, solver=solver)
    return None if x is None else np.asarray(x, dtype=float)


def _scaled(u: np.ndarray, max_step: np.ndarray) -> np.ndarray:
    worst = float(np.max(np.abs(u) / max_step)) if u.size else 0.0
    return u / worst if worst > 1.0 else u


def solve_within(P: np.ndarray, c: np.ndarray, cons: StepConstraints,
                 solver: str = "quadprog", tol: float = 1e-12) -> np.ndarray | None:
    """The QP step within the limits, scaled down to ``cons.max_step`` with its direction
    kept; every limit holds exactly (:meth:`StepConstraints.violation` <= ``tol``).

    1. Solve with the distance limits linearised at the current pose (t = 0), scale.
    2. If the scaled step curves past a distance limit, solve again with the rows made for
       steps as long as that one (a few rounds); if it breaks a bound or a row (only where
       the current pose is already within a step of a limit and scaling moved it), solve
       with the per-step box among the bounds.
    3. If a limit is still broken, the step is shortened along its direction until none is
       (or, where staying put breaks one, until it is broken least).
    None when the linear rows leave no feasible step at all.
    """
    t, box, u = 0.0, None, None
    for _ in range(4):
        v = solve_qp(P, c, cons, solver, t=t, box=box)
        if v is None:
            return u
        u = _scaled(np.asarray(v, dtype=float), cons.max_step)
        if cons.violation(u) <= tol:
            return u
        change = max((float(np.linalg.norm(lim.M @ u)) for lim in cons.distances), default=0.0)
        if any(lim.violation(u) > tol for lim in cons.distances) and change > t:
            t = 1.05 * change
        else:
            box = cons.max_step
    return _shortened(u, cons, tol)


def _shortened(u: np.ndarray, cons: StepConstraints, tol: float) -> np.ndarray:
    """The longest s u, s in [0, 1], that keeps every limit (bisection)."""
    floor = cons.violation(np.zeros_like(u)) + tol
    if cons.violation(u) <= floor:
        return u
    lo, hi = 0.0, 1.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if cons.violation(mid * u) <= floor:
            lo = mid
        else:
            hi = mid
    return lo * u


def project(u: np.ndarray, cons: StepConstraints) -> np.ndarray:
    """The feasible increment nearest to ``u``: argmin |v - u|^2 within the limits (scaled
    to the per-step limits), or ``u`` clipped to the bounds if no step is feasible."""
    u = np.asarray(u, dtype=float)
    v = solve_within(_eye(u.size), u, cons)
    return v if v is not None else np.clip(u, cons.lower, cons.upper)
