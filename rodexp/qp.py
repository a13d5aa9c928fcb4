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

Warm start (``warm``, an :class:`ActiveSet`; the constrained MPC passes its own with
``warm_start=true``): a loop
solves nearly the same QP every step, and its active limits rarely change from one step to
the next. Each solve first guesses the active rows (those of the previous solve at the same
round of :func:`solve_within`; none at the start), solves the equality-constrained KKT
system for them and accepts the result only when it is provably the QP's minimiser
(:func:`_active_set_solve` says when); otherwise the named solver solves it and its active
rows become the next guess. An accepted guess skips the solver, and the result is the
solver's up to the rounding of the two solves (not bit for bit). In Python the guess costs
about half a quadprog call with one active row and about a whole one with two or three, so
it pays where the active rows persist (see the MPC's ``warm_start``).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import lapack as _lapack

from rodexp.interfaces import StepConstraints

__all__ = ["solve_qp", "solve_within", "project", "ActiveSet", "SOLVERS"]

SOLVERS = ("quadprog", "clarabel", "osqp", "cvxopt", "daqp", "highs", "piqp", "proxqp")

_EYE: dict[int, np.ndarray] = {}
_ROUNDS = 4  # QP solves per solve_within at most
_TRIES = 2  # guesses per warm-started solve: the stored one and one correction


def _eye(q: int) -> np.ndarray:
    e = _EYE.get(q)
    if e is None:
        e = _EYE[q] = np.eye(q)
    return e


_BOX_CT: dict[int, np.ndarray] = {}


def _quadprog(P, c, lower, upper, A, b) -> tuple[np.ndarray | None, np.ndarray]:
    """quadprog: min 1/2 x^T G x - a^T x  s.t.  C^T x >= b. Its Cholesky factorisation can
    fail on a P that is positive definite but badly scaled (a Jacobian in pixels next to a
    small Q): then the problem is scaled to a unit diagonal and given a small ridge.
    Returns (u or None, quadprog's ``iact``: see :func:`_rows_of`)."""
    import quadprog

    q = c.size
    eye = _eye(q)
    box = _BOX_CT.get(q)
    if box is None:
        box = _BOX_CT[q] = np.concatenate([eye, -eye], axis=1)
        box.flags.writeable = False
    Ct = np.concatenate([box, -A.T], axis=1)  # C^T x >= b  <=>  the limits
    bb = np.concatenate([lower, -upper, -b])
    none = np.zeros(0, dtype=np.int32)
    try:
        out = quadprog.solve_qp(P, c, Ct, bb, 0)
        return out[0], out[5]
    except ValueError as exc:
        if "positive definite" not in str(exc):
            return None, none  # no feasible point
    d = np.sqrt(np.maximum(np.diag(P), 1e-300))
    Ps = P / np.outer(d, d)
    Cs = Ct / d[:, None]
    for ridge in (0.0, 1e-12, 1e-9, 1e-6):
        try:
            out = quadprog.solve_qp(Ps + ridge * eye, c / d, Cs, bb, 0)
            return out[0] / d, out[5]
        except ValueError as exc:
            if "positive definite" not in str(exc):
                return None, none
    return None, none


def _rows_of(iact: np.ndarray) -> tuple[int, ...]:
    """quadprog's active constraints (1-based, its order [lower, upper, rows]) as row
    numbers of :class:`ActiveSet`."""
    return tuple(sorted(int(i) - 1 for i in iact.tolist() if i > 0))


class ActiveSet:
    """The warm start of :func:`solve_qp` / :func:`solve_within`: the QP rows active at the
    last solution of each round, tried first at the next solve of the same round.

    The QP's rows ``G u <= h`` are numbered: ``0 .. q-1`` the bounds ``u >= lower``,
    ``q .. 2q-1`` the bounds ``u <= upper``, ``2q ..`` the rows ``A u <= b`` of
    :meth:`~rodexp.interfaces.StepConstraints.linear` in their order (the numbering
    quadprog's ``iact`` uses). ``rows[k]``: the guess for round k (empty at the start);
    ``n_solves``: solves that tried a guess; ``n_accepted``: those the guess solved (the
    solver was skipped).
    """

    __slots__ = ("rows", "n_solves", "n_accepted", "misses", "n_skipped")

    def __init__(self) -> None:
        self.rows: list[tuple[int, ...]] = [()] * _ROUNDS
        self.n_solves = 0
        self.n_accepted = 0
        self.misses = [0] * _ROUNDS  # guesses refused in a row, per round
        self.n_skipped = 0

    def worth_trying(self, round_: int) -> bool:
        """Whether to try the guess of ``round_``: after two refused in a row, it is skipped
        twice, tried at the third solve, then at every fourth while it keeps being refused
        (a guess costs about half a solver call here; when the
        active limits change at every call, as for independent random commands, the
        solver alone is cheaper). Counts the skipped solves in ``n_skipped``."""
        m = self.misses[round_]
        if m < 2 or m % 4 == 0:
            return True
        self.misses[round_] = m + 1
        self.n_skipped += 1
        return False

    @property
    def accept_rate(self) -> float:
        """n_accepted / n_solves (nan before the first solve)."""
        return self.n_accepted / self.n_solves if self.n_solves else float("nan")

    def __repr__(self) -> str:
        return (f"ActiveSet(rows={self.rows!r}, n_solves={self.n_solves}, "
                f"n_accepted={self.n_accepted})")


def _active_set_solve(P, c, lower, upper, A, b, rows: tuple[int, ...], tries: int = 0
                      ) -> tuple[np.ndarray | None, tuple[int, ...]]:
    """The minimiser of ``1/2 u^T P u - c^T u`` s.t. ``G u <= h`` (the rows of
    :class:`ActiveSet`: ``lower <= u <= upper``, ``A u <= b``), found from the guess
    ``rows`` of its active set W, or None when the guess (and ``tries - 1`` corrections of
    it) cannot be shown to give it. P (q, q) symmetric. Returns (u or None, the last W).

    For a W, with the Cholesky factor of P (LAPACK potrf, once; potrs per W) and
    ``G_W`` (w, q) its rows::

        u0 = P^-1 c,  X = P^-1 G_W^T,  (G_W X) lam = G_W u0 - h_W,  u = u0 - X lam

    the KKT system of the equality-constrained problem: ``P u - c + G_W^T lam = 0`` and
    ``G_W u = h_W``. The result is accepted only when

    1. P is positive definite as factorised (potrf succeeds) and ``G_W X`` (w, w) is
       regular (the rows of W independent);
    2. dual feasibility: every multiplier ``lam_j >= 0`` (no tolerance);
    3. primal feasibility: every row outside W holds, ``G_i u <= h_i`` (no tolerance; the
       rows of W hold with equality by construction).

    Then (u, lam) satisfies the KKT conditions of the QP: stationarity and the active rows
    to the rounding of the triangular solves (relative error about eps cond(P)), the signs
    and the inactive rows exactly as computed. For a convex QP the KKT conditions are
    sufficient, and P > 0 makes the minimiser unique: u is THE minimiser, the point any
    exact solver (quadprog) returns, to the accuracy of the solves (about 1e-15 relative for
    a well-conditioned P; up to 5e-10 measured where J^T J is rank-deficient and only Q
    keeps P regular). A degenerate problem (a multiplier or an inactive row's slack zero to
    rounding) may fail 2. or 3. and go to the solver: that costs time, never accuracy.

    A W that fails is corrected as in a primal-dual active-set step (Hintermueller, Ito &
    Kunisch 2002): the rows with a negative multiplier leave it, the violated rows join it.
    That only chooses the next guess; what is accepted is checked as above.
    """
    q = c.size
    tries = tries or _TRIES
    L, info = _lapack.dpotrf(P, lower=1, clean=0)
    if info != 0:
        return None, rows
    lo, up = lower.tolist(), upper.tolist()
    m = A.shape[0]
    Al, bl = (A.tolist(), b.tolist()) if m else ([], [])
    # a guess made for other rows (a distance with no rows at |d| = 0, another q) is cut
    W, seen = tuple(i for i in rows if i < 2 * q + m), set()
    u0 = None
    for _ in range(tries):
        seen.add(W)
        w = len(W)
        if w > q:  # more active rows than unknowns: dependent
            return None, W
        if w == 0:
            if u0 is None:
                u0, info = _lapack.dpotrs(L, c, lower=1)
                if info != 0:
                    return None, W
            u, ul, neg = u0, u0.tolist(), ()
        else:
            # the right-hand sides [c, G_W^T] (q, 1 + w) and h_W
            R = np.zeros((q, w + 1), order="F")
            R[:, 0] = c
            hw = []
            for j, i in enumerate(W, start=1):
                if i < q:
                    R[i, j] = -1.0
                    hw.append(-lo[i])
                elif i < 2 * q:
                    R[i - q, j] = 1.0
                    hw.append(up[i - q])
                else:
                    R[:, j] = A[i - 2 * q]
                    hw.append(bl[i - 2 * q])
            X, info = _lapack.dpotrs(L, R, lower=1)
            if info != 0:
                return None, W
            if w == 1:  # the usual case, in Python floats: one row, a scalar S
                u0l, x = X.T.tolist()
                gl = R[:, 1].tolist()
                S = sum([a * b for a, b in zip(gl, x, strict=True)])
                r = sum([a * b for a, b in zip(gl, u0l, strict=True)]) - hw[0]
                lam = [r / S if S != 0.0 else math.nan]
                ul = [a - lam[0] * b for a, b in zip(u0l, x, strict=True)]
                u = np.array(ul)
            else:
                u0, Xw = X[:, 0], X[:, 1:]
                Gw = R[:, 1:].T
                _, _, lam_a, info = _lapack.dgesv(Gw.dot(Xw), Gw.dot(u0) - hw)
                if info != 0:
                    return None, W
                lam = lam_a.tolist()
                u = u0 - Xw.dot(lam_a)
                ul = u.tolist()
            neg = tuple(i for i, x in zip(W, lam, strict=True) if not x >= 0.0)
        if not math.isfinite(sum(ul)):
            return None, W
        # the rows' values G_i u - h_i (lower - u, u - upper, A u - b)
        viol = [i for i in range(q) if lo[i] - ul[i] > 0.0 and i not in W]
        viol += [q + i for i in range(q) if ul[i] - up[i] > 0.0 and q + i not in W]
        for k in range(m):
            if 2 * q + k not in W and sum([a * b for a, b in zip(Al[k], ul, strict=True)]
                                          ) - bl[k] > 0.0:
                viol.append(2 * q + k)
        if not neg and not viol:
            return u, W
        W = tuple(sorted(set(W).difference(neg).union(viol)))
        if W in seen:
            break
    return None, W


def solve_qp(P: np.ndarray, c: np.ndarray, cons: StepConstraints, solver: str = "quadprog",
             t: float | None = None, box: np.ndarray | None = None,
             warm: ActiveSet | None = None, round_: int = 0) -> np.ndarray | None:
    """The minimiser u (q,) with the limits as linear rows (distance rows for steps that
    change the distance vector by at most ``t``; None: the largest step within max_step),
    and within ``+-box`` (q,) per DOF if given; None when the rows leave no feasible u (or
    the solver fails). With ``warm`` (:class:`ActiveSet`), its guess for round ``round_``
    is tried first (module docstring) and the solver's active rows replace it when the
    solver is needed."""
    P = np.asarray(P, dtype=float)
    return _solve_qp(0.5 * (P + P.T), np.asarray(c, dtype=float), cons, solver, t, box,
                     warm, round_)


def _solve_qp(P, c, cons, solver, t, box, warm, round_):
    """:func:`solve_qp` with P symmetric and P, c float arrays."""
    lower, upper = cons.lower, cons.upper
    if box is not None:
        lower, upper = np.maximum(lower, -box), np.minimum(upper, box)
    A, b = cons.linear(t)
    if warm is not None and warm.worth_trying(round_):
        warm.n_solves += 1
        u, rows = _active_set_solve(P, c, lower, upper, A, b, warm.rows[round_])
        warm.misses[round_] = 0 if u is not None else warm.misses[round_] + 1
        if u is not None:
            warm.n_accepted += 1
            warm.rows[round_] = rows
            return u
    if solver == "quadprog":
        u, iact = _quadprog(P, c, lower, upper, A, b)
        if warm is not None and u is not None:
            warm.rows[round_] = _rows_of(iact)
        return u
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
    if x is None:
        return None
    x = np.asarray(x, dtype=float)
    if warm is not None:  # the rows this solver's (inexact) solution holds with equality
        slack = np.concatenate([x - lower, upper - x, b - A.dot(x)])
        scale = 1.0 + np.abs(np.concatenate([lower, upper, b]))
        warm.rows[round_] = tuple(np.flatnonzero(slack <= 1e-7 * scale).tolist())
    return x


def _scaled(u: np.ndarray, max_step: np.ndarray) -> np.ndarray:
    """u divided by its worst ratio ``max_i |u_i| / max_step_i`` when that is above 1."""
    try:  # Python floats: the same divisions and maximum, without NumPy's per-call cost
        ratios = [abs(x) / m for x, m in zip(u.tolist(), max_step.tolist(), strict=True)]
    except (ZeroDivisionError, ValueError):
        ratios = None
    if ratios is not None and math.isfinite(sum(ratios)):
        worst = max(ratios) if ratios else 0.0
    else:  # zero, NaN or inf limits or steps: NumPy's rules, as always
        worst = float(np.max(np.abs(u) / max_step)) if u.size else 0.0
    return u / worst if worst > 1.0 else u


def solve_within(P: np.ndarray, c: np.ndarray, cons: StepConstraints,
                 solver: str = "quadprog", tol: float = 1e-12,
                 warm: ActiveSet | None = None) -> np.ndarray | None:
    """The QP step within the limits, scaled down to ``cons.max_step`` with its direction
    kept; every limit holds exactly (:meth:`StepConstraints.violation` <= ``tol``).

    1. Solve with the distance limits linearised at the current pose (t = 0), scale.
    2. If the scaled step curves past a distance limit, solve again with the rows made for
       steps as long as that one (a few rounds); if it breaks a bound or a row (only where
       the current pose is already within a step of a limit and scaling moved it), solve
       with the per-step box among the bounds.
    3. If a limit is still broken, the step is shortened along its direction until none is
       (or, where staying put breaks one, until it is broken least).
    None when the linear rows leave no feasible step at all. ``warm``: the warm start of
    every round's solve (:class:`ActiveSet`, module docstring).
    """
    P = np.asarray(P, dtype=float)
    P, c = 0.5 * (P + P.T), np.asarray(c, dtype=float)
    t, box, u = 0.0, None, None
    for k in range(_ROUNDS):
        v = _solve_qp(P, c, cons, solver, t, box, warm, k)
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
