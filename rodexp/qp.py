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

__all__ = ["solve_qp", "SOLVERS"]

SOLVERS = ("quadprog", "clarabel", "osqp", "cvxopt", "daqp", "highs", "piqp", "proxqp")


def _stack(cons: StepConstraints) -> tuple[np.ndarray, np.ndarray]:
    """The limits as G u <= h (box rows first, then A)."""
    q = cons.lower.size
    eye = np.eye(q)
    G = np.vstack([eye, -eye, cons.A.reshape(-1, q)])
    h = np.concatenate([cons.upper, -cons.lower, cons.b.reshape(-1)])
    return G, h


def solve_qp(P: np.ndarray, c: np.ndarray, cons: StepConstraints,
             solver: str = "quadprog") -> np.ndarray | None:
    """The minimiser u (q,), or None when the limits leave no feasible u (or the solver
    fails); the caller decides what to do then."""
    G, h = _stack(cons)
    P = np.asarray(P, dtype=float)
    P = 0.5 * (P + P.T)
    c = np.asarray(c, dtype=float)
    if solver == "quadprog":
        import quadprog

        # quadprog: min 1/2 x^T G x - a^T x  s.t.  C^T x >= b. Its Cholesky factorisation
        # can fail on a P that is positive definite but badly scaled (a Jacobian in pixels
        # next to a small Q): scale the problem to a unit diagonal, then add a small ridge.
        d = np.sqrt(np.maximum(np.diag(P), 1e-300))
        Ps = P / np.outer(d, d)
        for ridge in (0.0, 1e-12, 1e-9, 1e-6):
            try:
                xs = quadprog.solve_qp(Ps + ridge * np.eye(len(d)), c / d, -(G / d).T, -h, 0)[0]
                return np.asarray(xs) / d
            except ValueError as exc:  # not positive definite, or no feasible point
                if "positive definite" not in str(exc):
                    return None
        return None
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
