"""Small dense QPs over the next increment u (q,): what the constrained controller and the
planner's path following solve every step.

    minimise 1/2 u^T P u - c^T u   s.t.   lower <= u <= upper,  A u <= b

with P (q, q) symmetric positive definite and the limits of a
:class:`~rodexp.interfaces.StepConstraints`. The default solver is quadprog (Goldfarb-Idnani
dual active set, dense; about 20 us at q = 6 with 14 limits), called directly; any other
solver that qpsolvers knows (``clarabel``, ``osqp``, ...) can be named instead and goes
through qpsolvers' common interface.
"""

from __future__ import annotations

import numpy as np

from rodexp.interfaces import StepConstraints

__all__ = ["solve_qp", "project", "SOLVERS"]

SOLVERS = ("quadprog", "clarabel", "osqp", "cvxopt", "daqp", "highs", "piqp", "proxqp")


_EYE: dict[int, np.ndarray] = {}


def _eye(q: int) -> np.ndarray:
    e = _EYE.get(q)
    if e is None:
        e = _EYE[q] = np.eye(q)
    return e


def _stack(cons: StepConstraints) -> tuple[np.ndarray, np.ndarray]:
    """The limits as G u <= h (box rows first, then A)."""
    q = cons.lower.size
    eye = _eye(q)
    G = np.vstack([eye, -eye, cons.A.reshape(-1, q)])
    h = np.concatenate([cons.upper, -cons.lower, cons.b.reshape(-1)])
    return G, h


def _quadprog(P: np.ndarray, c: np.ndarray, cons: StepConstraints) -> np.ndarray | None:
    """quadprog: min 1/2 x^T G x - a^T x  s.t.  C^T x >= b. Its Cholesky factorisation can
    fail on a P that is positive definite but badly scaled (a Jacobian in pixels next to a
    small Q): then the problem is scaled to a unit diagonal and given a small ridge."""
    import quadprog

    q = c.size
    eye = _eye(q)
    A = cons.A.reshape(-1, q)
    Ct = np.concatenate([eye, -eye, -A.T], axis=1)  # C^T x >= b  <=>  G x <= h
    b = np.concatenate([cons.lower, -cons.upper, -cons.b.reshape(-1)])
    try:
        return quadprog.solve_qp(P, c, Ct, b, 0)[0]
    except ValueError as exc:
        if "positive definite" not in str(exc):
            return None  # no feasible point
    d = np.sqrt(np.maximum(np.diag(P), 1e-300))
    Ps = P / np.outer(d, d)
    Cs = Ct / d[:, None]
    for ridge in (0.0, 1e-12, 1e-9, 1e-6):
        try:
            return quadprog.solve_qp(Ps + ridge * eye, c / d, Cs, b, 0)[0] / d
        except ValueError as exc:
            if "positive definite" not in str(exc):
                return None
    return None


def solve_qp(P: np.ndarray, c: np.ndarray, cons: StepConstraints,
             solver: str = "quadprog") -> np.ndarray | None:
    """The minimiser u (q,), or None when the limits leave no feasible u (or the solver
    fails); the caller decides what to do then."""
    P = np.asarray(P, dtype=float)
    P = 0.5 * (P + P.T)
    c = np.asarray(c, dtype=float)
    if solver == "quadprog":
        return _quadprog(P, c, cons)
    G, h = _stack(cons)
    import qpsolvers

    if solver not in qpsolvers.available_solvers:
        raise ValueError(
            f"QP solver {solver!r} is not installed; available: "
            f"{', '.join(qpsolvers.available_solvers)}"
        )
    if solver in ("clarabel", "osqp", "highs", "piqp", "proxqp"):  # sparse interfaces
        from scipy import sparse

        P, G = sparse.csc_matrix(P), sparse.csc_matrix(G)
    x = qpsolvers.solve_qp(P, -c, G, h, solver=solver)
    return None if x is None else np.asarray(x, dtype=float)


def project(u: np.ndarray, cons: StepConstraints) -> np.ndarray:
    """The feasible increment nearest to ``u``: argmin |v - u|^2 s.t. the limits (quadprog).
    Falls back to ``u`` clipped to the bounds if the limits leave no feasible point."""
    u = np.asarray(u, dtype=float)
    v = _quadprog(_eye(u.size), u, cons)
    return v if v is not None else np.clip(u, cons.lower, cons.upper)
