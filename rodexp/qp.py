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
    c = np.asarray(c, dtype=float)
    if solver == "quadprog":
        import quadprog

        try:
            # quadprog: min 1/2 x^T G x - a^T x  s.t.  C^T x >= b
            return np.asarray(quadprog.solve_qp(P, c, -G.T, -h, 0)[0])
        except ValueError:  # "constraints are inconsistent, no solution"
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
