"""Jacobian update rules as pure functions on NumPy arrays (paper Sec. 3.3, eq. 4-7).

Symbols (``rodexp.interfaces``): ``J: (p, q)`` estimate of the deformation Jacobian,
``u: (q,)`` motion of the grasped DOFs, ``y: (p,)`` the feature change it caused, and the
residual ``r = y - J u: (p,)``. Every rule returns a new array and never modifies its inputs.

Rectangular quasi-Newton updates
--------------------------------
R1 (Broyden's "good" update) is defined for any ``p x q``. The textbook SR1, DFP and BFGS
formulas update a *square, self-adjoint* matrix ``B`` with ``B s = y``: they use ``y`` and
``r`` both as range vectors and as domain covectors (``r y^T``, ``y^T s``), which needs an
identification of the range ``R^p`` with the domain ``R^q``. The paper prints them for
``p = 4, q = 2 / 6``, where they are not well-typed (``r y^T`` is p x p where a p x q
change is needed, and ``y^T s`` pairs a p-vector with a q-vector).

rodexp makes the identification explicit with a *frame* ``Q: (p, q)``, a partial isometry
(``Q Q^T Q = Q``). Every J has a polar decomposition ``J = Q S`` (``Q = U_k V_k^T``,
``S = V_k diag(sigma) V_k^T`` symmetric PSD, from the thin SVD): in its own frame every matrix
is "symmetric". For a given frame the rules work on the symmetric core; with ``P_D = Q^T Q``::

    C = Q^T J,  S = P_D (C + C^T) P_D / 2,  J_pre = J + Q (S - C)  (= J if Q^T J = S)
    mu = geometric mean of the non-zero singular values of S (1 if S = 0)
    S_c = S + mu (I - P_D)                                    (completed core, q x q)
    c = Q^T y + mu (I - P_D) u         ("y seen in the domain"; c = S_c u when y = J_pre u)
    r = y - J_pre u,  r_c = Q^T r = c - S_c u,  r_perp = (I - Q Q^T) r

and the textbook update of the core ``S_c`` with the pair ``(u, c)`` gives ``dS``; the part
of the residual outside range(Q), where there is no symmetry, gets a rank-one least-change
update. ``J_new = J_pre + Q dS + r_perp v^T / (v^T u)``, so ``J_new u = y`` exactly (``Q``
kills the completion ``mu (I - P_D)``, which only sets the weight of the domain directions
the frame does not see). With ``Q = I`` and symmetric J (p = q) ``J_pre = J``, ``S_c = J``,
``c = y``, ``r_perp = 0``: the rules are *literally* the textbook ones (tested).

The frame matters. With the default ``Q = polar(J)`` the rules reduce to the textbook ones
for square SPD J, but the frame of the iterates never moves (the symmetric core update keeps
``polar(J_new) = Q`` while the core stays positive definite), so they cannot learn a
Jacobian whose polar factor differs from that of J0 -- just as textbook SR1/DFP/BFGS keep a
symmetric B symmetric forever and cannot learn a nonsymmetric map from B0 = I (tested).
A deformation Jacobian has no symmetry, so the estimator plugins learn the frame from the
data: ``Q = polar(A)`` with ``A`` a companion R1 estimate (no structural assumption), which
converges to the polar factor ``Q_*`` of the true Jacobian; in that frame the true Jacobian
*is* symmetric (``Q_*^T J_* = S_*``) and each method's structure is valid. ``J_pre``
re-projects the current estimate onto the (new) frame. See ``broyden.py``.

All four secant updates are homogeneous of degree 0 in the pair ``(u, y)``, so they are
evaluated on ``(u / |u|, y / |u|)``: no overflow for huge inputs and thresholds that do not
depend on units.

Which rectangular forms, and why (issue 15)
-------------------------------------------
Candidates compared (``tests/plugins/test_estimators.py``, ``rodexp task=bench_loop``):

* Least-change secant updates in a weighted norm (Dennis & Moré 1977; Dennis & Schnabel
  1983, ch. 8): ``min |(J_new - J) M^{-1/2}|_F`` subject to ``J_new u = y`` gives the
  rank-one ``J + r (M u)^T / (u^T M u)`` for any SPD ``M (q, q)``; only the domain weight
  matters for a rectangular J. ``M = I`` is R1 (Broyden's "good" update); Broyden's "bad"
  update (Broyden 1965, the least change of an inverse model) written for J is
  ``J + r (J^T y)^T / (y^T J u)``, i.e. ``M ~ J^T J``, the Gauss-Newton model. Every such
  rule is secant and well typed for any p x q, but none is SR1, DFP or BFGS: their textbook
  forms are rank two (DFP, BFGS) or use ``r`` as a covector (SR1), so none reduces to them.
  Their recovery is governed by the conditioning of M: ``E_new = E (I - u (Mu)^T/(u^T Mu))``
  contracts ``|E M^{-1/2}|_F``, fastest for ``M = I``.
* SR1 / DFP / BFGS "where the symmetric structure exists". A p x q map has none: a symmetric
  structure needs an identification of R^p with R^q. The Gauss-Newton model ``J^T J`` is
  symmetric, but a quasi-Newton update of ``B ~ J^T J`` gives ``B u = J^T y``, not
  ``J u = y``, and no J follows from B (only up to a rotation). At p = q the literal textbook
  formulas apply to J itself, but they add symmetric corrections only (SR1, DFP) and so never
  learn the skew part of a non-symmetric map (tested); BFGS's ``J u u^T J`` term is not even
  well defined for non-symmetric J. So every J must be made symmetric in some frame: the
  frame is the design choice. Its own polar frame makes the rule textbook for SPD J but
  freezes the frame (``frame='polar'``, tested); the frame of the estimate relative to a
  companion R1 estimate A, ``G = A, F = A^+``, makes DFP collapse to R1 (exactly for
  p >= q: the core's data pair becomes ``(u, u)``). Kept: the polar frame of a companion R1
  estimate (``frame='learned'``), in which the true map *is* symmetric once the companion
  has converged.

  Measured (40 draws per shape, the contract suite's rule, ``tau = 0``; fraction of draws
  <= 1e-2): bad Broyden 40/25/0/0 of 40 at 4 x 2 / 3 x 3 / 4 x 6 / 6 x 6; DFP with Q = I
  (3 x 3, 6 x 6) and with its own polar frame: 0 or 1 of 40 (diverging); DFP in the
  relative frame: as R1; the kept frame: see below.
* The dynamic Broyden update of uncalibrated visual servoing (Piepmeier, McMurray & Lipkin
  2004), ``J + (y - J u - (ds*/dt) dt) u^T W / (u^T W u)`` with an exponentially weighted
  ``W`` (an RLS form), adds a term for a moving target. The targets here are constant
  (ds*/dt = 0), where it is R1 (unweighted) or ``rls`` with forgetting (weighted), both
  registered.

What made the previous design (the same rules, ``tau = 0``) miss the recovery rule is not
the frame: textbook DFP and BFGS themselves miss it on exactly symmetric SPD maps from SPD
starts (6 x 6: 9 and 6 of 40 draws above 1e-2, tested), because they correct errors in
weighted norms that are ill-conditioned along the directions of small curvature (Powell 1986,
"How bad are the BFGS and DFP methods when the objective function is quadratic?"). PSB, the
same variational problem in the Frobenius norm (Dennis & Moré 1977, Sec. 7), and SR1 (finite
termination on a quadratic) do not. Hence the safeguard ``tau``: each step's pair is tested
with the method's own cosine, and a pair that fails it gets a PSB step of the core instead
(status ``updated_psb``, still exactly secant):

* SR1: ``|r_c^T u| >= tau |r_c| |u|`` (Nocedal & Wright eq. 6.26 with r = tau; default 0.1);
* DFP: ``c^T u >= tau |c| |u|`` (the curvature pair's angle; default 0.8);
* BFGS: the same and ``u^T S_c u >= tau |S_c u| |u|`` (default 0.8).

``tau = 0`` (the rules' default, ``estimator.tau=0`` for the plugins) is the previous design
and the literal textbook rule in the frame. With the defaults the plugins hold the contract
suite's recovery rule at 4 x 2, 3 x 3, 4 x 6 and 6 x 6, draw by draw, as R1 does (DFP 0.7
instead of 0.8 already misses 2 of 40 at 6 x 6); on well-conditioned symmetric data they are
the textbook formulas (tested). About 3 to 27 % of the steps of a 6 x 6 recovery are PSB
steps for DFP and BFGS (6 to 11 % for SR1).

Degenerate data (guards)
------------------------
A rule returns ``J`` unchanged (the same object) and, with ``full_output=True``, a status:

* ``|u| < u_min`` (or ``u`` not finite) -> ``skipped_small_u``: no information in the move;
* the denominator ``v^T u`` is small, ``|v^T u| <= eps |v| |u|`` (Nocedal & Wright, eq. 6.26,
  r = 1e-8, for SR1; the same relative test for every rank-one denominator) ->
  ``skipped_degenerate``;
* any non-finite intermediate or result -> ``skipped_nonfinite``;
* ``r = 0`` (to rounding) -> ``exact``: the secant condition already holds, nothing changes
  (for SR1/DFP/BFGS in a given frame: nothing beyond the re-projection ``J_pre``).

No rule ever returns NaN or inf for finite ``J``.

Step factor: ``J_new = J_pre + step * dJ`` (``J_pre = J`` for R1 and in the default frame),
so ``J_new u - y = (1 - step)(J_pre u - y)``: a documented relaxation of the secant
condition for ``0 < step < 1``.

Paper-literal forms
-------------------
``r1_paper``, ``sr1_paper``, ``dfp_paper``, ``bfgs_paper`` are the printed eq. 4-7 with each
matrix division written as ``pinv`` of the outer product, as in the authors' MATLAB code.
Since ``pinv(a b^T) = b a^T / (|a|^2 |b|^2)``, SR1 and BFGS written that way equal R1, and DFP
does not satisfy the secant condition (the tests show both).

How a step is computed
----------------------
An estimator plugin's ``update()`` calls its ``_step()`` (``broyden.py``), which calls:

* ``unit_pair(u, y, u_min)``: the one guard (non-finite data, tiny moves) and the scaled
  pair ``(u/|u|, y/|u|)``;
* ``r1_step(J, pair, step)``: R1 (also the companion estimate of the learned frame);
* the frame: ``polar_frame(A)`` (one LAPACK call, gesdd) or ``identity_frame(n)``;
* ``quasi_newton_step(kind, J, pair, frame, ...)``: SR1 / DFP / BFGS, where each method's
  formula is written out; the numerical kernels are ``_core`` (the symmetric core and the
  data seen in the domain, in fused products) and ``_typical_gain`` (``mu``, one LAPACK call,
  syevd).

The public rules ``r1``, ``sr1``, ``dfp``, ``bfgs`` check their input and call the same
functions. Products are written ``a.dot(b)``: the same BLAS call as ``a @ b`` (the same
numbers) with less per-call overhead on these tiny arrays.
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import NamedTuple

import numpy as np
from scipy.linalg import lapack as _lapack

__all__ = [
    "UpdateStatus",
    "check_shapes",
    "polar",
    "r1",
    "sr1",
    "dfp",
    "bfgs",
    "r1_paper",
    "sr1_paper",
    "dfp_paper",
    "bfgs_paper",
    "rls",
    "textbook_sr1",
    "textbook_dfp",
    "textbook_bfgs",
    "textbook_psb",
    "DEFAULT_EPS",
    "DEFAULT_U_MIN",
]

DEFAULT_EPS = 1e-8
"""Relative threshold of the denominator tests (Nocedal & Wright, Numerical Optimization,
2nd ed., eq. 6.26)."""

DEFAULT_U_MIN = 1e-12
"""Moves shorter than this (in the units of ``u``: metres / radians) carry no information."""

_EPS_MACH = float(np.finfo(float).eps)


class UpdateStatus(StrEnum):
    """What an update did. ``skipped`` statuses leave ``J`` unchanged."""

    UPDATED = "updated"
    FALLBACK = "updated_psb"
    EXACT = "exact"
    SMALL_U = "skipped_small_u"
    DEGENERATE = "skipped_degenerate"
    NONFINITE = "skipped_nonfinite"

    @property
    def skipped(self) -> bool:
        return self.value.startswith("skipped")


# ----------------------------------------------------------------------------- helpers


def check_shapes(J: np.ndarray, u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
    """Return ``J, u, y`` as float arrays, or raise ValueError saying which shape is wrong."""
    J = np.asarray(J, dtype=float)
    if J.ndim != 2:
        raise ValueError(f"J must be a 2-D array (p, q), got shape {J.shape}")
    if not np.all(np.isfinite(J)):
        raise ValueError("J must be finite, got NaN or inf entries")
    p, q = J.shape
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.shape != (q,):
        raise ValueError(f"u must have shape (q,) = ({q},), got {u.shape}")
    if y.shape != (p,):
        raise ValueError(f"y must have shape (p,) = ({p},), got {y.shape}")
    return J, u, y


def _norm(v: np.ndarray) -> float:
    """Euclidean norm without overflow or underflow of the squares.

    Fast path: one dot product when the sum of squares is comfortably inside the float
    range (the usual case: a control step has to stay well under a millisecond); otherwise
    scale by the largest entry first.
    """
    ss = float(v @ v) if v.ndim == 1 else float(np.vdot(v, v))
    if 1e-280 < ss < 1e280:
        return math.sqrt(ss)
    m = float(np.max(np.abs(v))) if v.size else 0.0
    if m == 0.0 or not np.isfinite(m):
        return m
    return m * float(np.linalg.norm(v / m))


def _norm_ss(v: np.ndarray, ss: float) -> float:
    """``_norm(v)`` given ``ss = float(v @ v)`` (already computed): the same value, one dot
    product fewer."""
    if 1e-280 < ss < 1e280:
        return math.sqrt(ss)
    return _norm(v)


_INF = math.inf
_EYE: dict[int, np.ndarray] = {}


def _eye(n: int) -> np.ndarray:
    """A cached, read-only identity (n, n)."""
    e = _EYE.get(n)
    if e is None:
        e = np.eye(n)
        e.flags.writeable = False
        _EYE[n] = e
    return e


def _result(J, J_new, status, full_output):
    if status is UpdateStatus.UPDATED and not np.all(np.isfinite(J_new)):
        J_new, status = J, UpdateStatus.NONFINITE
    return (J_new, status) if full_output else J_new


def _all_finite(X: np.ndarray) -> bool:
    """True when every entry of X is finite: one sum of squares (inf and NaN propagate),
    and the entries one by one only when it is not finite (huge entries overflow it)."""
    v = X.ravel()
    return math.isfinite(float(v.dot(v))) or bool(np.isfinite(v).all())


def _check_step(step: float) -> None:
    if not (0.0 < step <= 1.0):
        raise ValueError(f"step must be in (0, 1], got {step}")


def _check_tau(tau: float) -> None:
    if not (0.0 <= tau < 1.0):
        raise ValueError(f"tau must be in [0, 1), got {tau}")


def _is_exact(n_r: float, n_y: float, Ju: np.ndarray) -> bool:
    """The exactness test ``|r| <= 4 eps (|y| + |J u|)`` of a residual ``r = y - J u``.
    ``|J u|`` is only computed when the bound ``|J u| <= |y| + |r|`` leaves it open."""
    if n_r > 4.0 * _EPS_MACH * (2.0 * n_y + n_r):
        return False
    return n_r <= 4.0 * _EPS_MACH * (n_y + _norm(Ju))


# ----------------------------------------------------------------------------- the guard


class UnitPair(NamedTuple):
    """The data of one step scaled by ``1/|u|`` (the rules are homogeneous of degree 0):
    ``uh = u/|u|: (q,)``, ``yh = y/|u|: (p,)`` and ``n_yh = |yh|``."""

    uh: np.ndarray
    yh: np.ndarray
    n_yh: float


def unit_pair(u: np.ndarray, y: np.ndarray, u_min: float) -> tuple[UnitPair | None, UpdateStatus]:
    """The one guard of every secant rule: ``(UnitPair, UPDATED)``, or ``(None, status)``
    with status ``skipped_nonfinite`` (u or y not finite) or ``skipped_small_u``
    (``|u| < u_min``). u, y: float arrays; call it under ``np.errstate(all="ignore")``.
    The finiteness tests are the sums of squares that also give the norms; the entries are
    tested one by one only when a sum is not finite or out of the float range."""
    un = _norm_ss(u, float(u.dot(u)))
    if not math.isfinite(un):
        return None, UpdateStatus.NONFINITE
    if un < u_min or un == 0.0:
        finite_y = float(y.dot(y)) < _INF or np.isfinite(y).all()
        return None, UpdateStatus.SMALL_U if finite_y else UpdateStatus.NONFINITE
    yh = y / un
    ss_yh = float(yh.dot(yh))
    if not ss_yh < _INF and not np.isfinite(yh).all():
        return None, UpdateStatus.NONFINITE
    return UnitPair(u / un, yh, _norm_ss(yh, ss_yh)), UpdateStatus.UPDATED


# ----------------------------------------------------------------------------- kernels


def polar(J: np.ndarray, rtol: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Polar decomposition ``J = Q S`` of a (p, q) matrix.

    Q: (p, q) partial isometry ``U_k V_k^T``, the nearest one to ``J`` in the Frobenius norm
    (orthogonal Procrustes); S: (q, q) symmetric PSD ``V_k diag(sigma_k) V_k^T``. Singular
    values ``<= rtol * sigma_max`` (default ``max(p, q) * eps``, as ``matrix_rank``) count as
    zero, so ``J = 0`` gives ``Q = 0, S = 0``. For square SPD ``J``: ``Q = I``, ``S = J``.
    """
    J = np.asarray(J, dtype=float)
    U, s, Vt, k = _svd_rank(J, rtol)
    Uk, sk, Vk = U[:, :k], s[:k], Vt[:k].T
    return Uk @ Vk.T, (Vk * sk) @ Vk.T


def _svd_rank(J, rtol=None):
    """Thin SVD of J (p, q) and its numerical rank k (``polar``'s rule)."""
    p, q = J.shape
    # LAPACK gesdd, as np.linalg.svd, without NumPy's per-call overhead (same results)
    U, s, Vt, info = _lapack.dgesdd(J, compute_uv=1, full_matrices=0)
    if info != 0:
        U, s, Vt = np.linalg.svd(J, full_matrices=False)
    if rtol is None:
        rtol = max(p, q) * _EPS_MACH
    sl = s.tolist()
    k = sum(1 for x in sl if x > rtol * sl[0]) if sl and sl[0] > 0 else 0
    return U, s, Vt, k


class Frame(NamedTuple):
    """An identification of feature and DOF space: ``Q: (p, q)`` a partial isometry of rank
    ``k``, and ``Vt: (k, q)`` orthonormal rows with ``Q^T Q = Vt^T Vt`` (the domain projector
    ``P_D``; only used when ``k < q``)."""

    Q: np.ndarray
    k: int
    Vt: np.ndarray


def polar_frame(A: np.ndarray) -> Frame:
    """The frame of the polar factor of a finite float (p, q) array: one LAPACK call (gesdd),
    ``Q = U_k V_k^T`` (``polar(A)[0]``)."""
    U, sv, Vt, info = _lapack.dgesdd(A, compute_uv=1, full_matrices=0)
    m = sv.shape[0]
    if info == 0 and sv[m - 1] > max(A.shape) * _EPS_MACH * sv[0]:  # full rank m: no slicing
        return Frame(U.dot(Vt), m, Vt)
    U, _, Vt, k = _svd_rank(A)
    return Frame(U[:, :k].dot(Vt[:k]), k, Vt[:k])


def identity_frame(n: int) -> Frame:
    """``Q = I`` (n, n): the literal textbook formulas (p = q = n)."""
    return Frame(_eye(n), n, _eye(n))


def _frame_of(J: np.ndarray, Q: np.ndarray | None) -> Frame:
    """The frame of the public rules' argument ``Q`` (checked), or polar(J) for None."""
    if Q is None:
        return polar_frame(J)
    p, q = J.shape
    Q = np.asarray(Q, dtype=float)
    if Q.shape != (p, q):
        raise ValueError(f"Q must have shape (p, q) = ({p}, {q}), got {Q.shape}")
    if not (np.all(np.isfinite(Q)) and np.allclose(Q @ Q.T @ Q, Q, rtol=0.0, atol=1e-8)):
        raise ValueError("Q must be a finite partial isometry (Q Q^T Q = Q), e.g. polar(A)[0]")
    _, sv, Vt = np.linalg.svd(Q, full_matrices=False)  # singular values 1 (k of them) or 0
    k = int(np.sum(sv > 0.5))
    return Frame(Q, k, Vt[:k])


def _typical_gain(Sk: np.ndarray, q: int) -> float:
    """``mu``: the geometric mean of the singular values of the symmetric core ``S = V Sk V^T``
    above ``q eps sigma_max`` (the |eigenvalues| of the symmetric Sk (k, k), one LAPACK call,
    syevd); 1 if S = 0, inf if S is not finite (or the eigensolver fails)."""
    w, _, info = _lapack.dsyevd(Sk, compute_v=0)
    sv = sorted(map(abs, w.tolist()), reverse=True)
    if info != 0 or not math.isfinite(sum(sv)):  # not finite (NaN propagates), or no solution
        return _INF
    if not sv or not sv[0] > 0.0:
        return 1.0
    tol = q * _EPS_MACH * sv[0]
    logs = [math.log(x) for x in sv if x > tol]
    return math.exp(sum(logs) / len(logs))


def _core(J: np.ndarray, frame: Frame, uh: np.ndarray, yh: np.ndarray) -> tuple:
    """The symmetric core of J (p, q) in ``frame`` and the data seen in the domain (module
    docstring), in fused products: ``(M, c, Su, rc, r_perp, mu)`` with ``M = S - Q^T J``
    (q, q) (``J_pre = J + Q M``; Q kills the completion of ``S_c``), ``c`` (q,),
    ``Su = S_c u`` (q,),
    ``rc = Q^T r = c - S_c u`` (q,), ``r_perp = (I - Q Q^T) r`` (p,) (None when
    ``Q Q^T = I``: k = p <= q) and ``mu`` the completion weight.
    With ``C = Q^T J`` and ``g = y - J u`` (the residual of J)::

        k = q (P_D = I):  S_c = sym(C),  c = Q^T y
        k < q:            Sk = Vt sym(C) Vt^T (k, k),  S = Vt^T Sk Vt,  mu = gain(Sk),
                          S_c = S + mu (I - P_D),  c = Q^T y + mu (I - P_D) u
        r_perp = (I - Q Q^T) g,  None when k = p (Q Q^T = I: nothing outside range(Q))

    (``(I - Q Q^T) J_pre = (I - Q Q^T) J``, so r_perp is the same for J and J_pre.)"""
    Q, k, Vt = frame
    p, q = J.shape
    QT = Q.T
    C = QT.dot(J)
    c = QT.dot(yh)
    r_perp = None
    if k < p:  # range(Q) is not all of R^p: the residual outside it
        g = yh - J.dot(uh)
        r_perp = g - Q.dot(QT.dot(g))
    if k == q:
        S = 0.5 * (C + C.T)
        Su = S.dot(uh)
        return S - C, c, Su, c - Su, r_perp, 1.0
    V = Vt.T
    Sk = Vt.dot(0.5 * (C + C.T)).dot(V)
    mu = _typical_gain(Sk, q)
    S = V.dot(Sk.dot(Vt))
    mu_u_perp = mu * (uh - V.dot(Vt.dot(uh)))  # mu (I - P_D) u
    Su = S.dot(uh)
    rc = c - Su  # the completion cancels: c_completed - S_c u = Q^T y - S u
    # Q kills the completion (Q (I - P_D) = 0): J_pre = J + Q (S - C)
    return S - C, c + mu_u_perp, Su + mu_u_perp, rc, r_perp, mu


def _sym2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a b^T + b a^T`` (n, n)."""
    return a[:, None] * b + b[:, None] * a


# ----------------------------------------------------------------------------- R1


def r1(
    J: np.ndarray,
    u: np.ndarray,
    y: np.ndarray,
    *,
    step: float = 1.0,
    eps: float = DEFAULT_EPS,
    u_min: float = DEFAULT_U_MIN,
    full_output: bool = False,
):
    """Broyden's "good" rank-one update (paper eq. 4; Broyden 1965).

        J_new = J + step * (y - J u) u^T / (u^T u)

    Shapes: J (p, q), u (q,), y (p,) -> J_new (p, q); any p, q. It is the least change of J
    in the Frobenius norm subject to ``J_new u = y`` (Dennis & Schnabel 1983, Sec. 8.1). The
    denominator ``u^T u`` only vanishes with ``u``, so the guards are ``|u| < u_min`` and
    non-finite data. ``full_output=True`` returns ``(J_new, UpdateStatus)``.
    """
    _check_step(step)
    J, u, y = check_shapes(J, u, y)
    with np.errstate(all="ignore"):
        pair, status = unit_pair(u, y, u_min)
        J_new, status = (J, status) if pair is None else r1_step(J, pair, step)
    return (J_new, status) if full_output else J_new


def r1_step(J: np.ndarray, pair: UnitPair, step: float = 1.0) -> tuple[np.ndarray, UpdateStatus]:
    """One R1 step on a finite J (p, q) and a guarded pair (``unit_pair``; under
    ``np.errstate(all="ignore")``): ``(J_new, status)``, J itself when nothing changes."""
    uh, yh, n_yh = pair
    Ju = J.dot(uh)
    r = yh - Ju
    n_r = _norm_ss(r, float(r.dot(r)))
    if not math.isfinite(n_r):
        return J, UpdateStatus.NONFINITE
    if _is_exact(n_r, n_yh, Ju):
        return J, UpdateStatus.EXACT
    dJ = r[:, None] * uh  # r u^T / (u^T u), |uh| = 1
    J_new = J + (dJ if step == 1.0 else step * dJ)
    if not _all_finite(J_new):
        return J, UpdateStatus.NONFINITE
    return J_new, UpdateStatus.UPDATED


# ----------------------------------------------------------------------------- SR1, DFP, BFGS


def quasi_newton_step(
    kind: str, J: np.ndarray, pair: UnitPair, frame: Frame, *, step: float = 1.0,
    eps: float = DEFAULT_EPS, tau: float = 0.0,
) -> tuple[np.ndarray, UpdateStatus]:
    """One SR1 / DFP / BFGS step (``kind``) of a finite J (p, q) in ``frame`` with a guarded
    pair (``unit_pair``), under ``np.errstate(all="ignore")``: ``(J_new, status)``.

    The formulas of ``sr1``, ``dfp`` and ``bfgs`` with the core of ``_core`` (u = uh, |u| = 1)::

        J_new = J + Q (M + step dS) + step r_perp w^T        (J_pre = J + Q M)

        sr1:  dS = r_c r_c^T / (r_c^T u)                               w = u
        dfp:  dS = (r_c c^T + c r_c^T) / (c^T u) - (r_c^T u) c c^T / (c^T u)^2
                                                                        w = c / (c^T u)
        bfgs: dS = c c^T / (c^T u) - (S_c u)(S_c u)^T / (u^T S_c u)    w = c / (c^T u)
        psb:  dS = r_c u^T + u r_c^T - (r_c^T u) u u^T                 w = u

    The safeguard: a pair that fails the method's cosine test at ``tau`` gets the PSB step.
    """
    uh, yh, n_yh = pair
    M, c, Su, rc, r_perp, mu = _core(J, frame, uh, yh)
    ss_rc, ss_c = float(rc.dot(rc)), float(c.dot(c))
    ss_rp = 0.0 if r_perp is None else float(r_perp.dot(r_perp))
    if math.isfinite(mu) and ss_rc + ss_rp < _INF and ss_c < _INF:
        n_r, n_rc, n_c = math.sqrt(ss_rc + ss_rp), math.sqrt(ss_rc), math.sqrt(ss_c)
    else:  # rare: not finite, or the squares overflow
        if not (math.isfinite(mu) and _all_finite(rc) and _all_finite(c)
                and (r_perp is None or _all_finite(r_perp))):
            return J, UpdateStatus.NONFINITE
        n_rc, n_c = _norm(rc), _norm(c)
        n_r = math.hypot(n_rc, 0.0 if r_perp is None else _norm(r_perp))
    if n_r <= 4.0 * _EPS_MACH * (2.0 * n_yh + n_r):  # possibly exact: J's, then J_pre's
        for J_exact in (J, J + frame.Q.dot(M)):
            Ju = J_exact.dot(uh)
            if _is_exact(_norm(yh - Ju), n_yh, Ju):
                return J_exact, UpdateStatus.EXACT

    status = UpdateStatus.UPDATED
    dS = None
    if kind == "sr1":
        den = float(rc.dot(uh))
        if n_rc == 0.0:  # the core already fits the pair: only r_perp is left
            dS, w = np.zeros_like(M), uh
        elif tau > 0.0 and not abs(den) >= tau * n_rc:
            status = UpdateStatus.FALLBACK
        elif not abs(den) > eps * n_rc:
            return J, UpdateStatus.DEGENERATE
        else:
            dS, w = rc[:, None] * (rc / den), uh
    else:
        cu = float(c.dot(uh))
        if tau > 0.0 and not cu >= tau * n_c:
            status = UpdateStatus.FALLBACK
        elif not abs(cu) > eps * n_c:
            return J, UpdateStatus.DEGENERATE
        elif kind == "dfp":
            w = c / cu
            dS = rc[:, None] * w + c[:, None] * (rc / cu) - float(rc.dot(uh)) * (w[:, None] * w)
        else:
            w = c / cu
            sSs, n_Su = float(uh.dot(Su)), _norm(Su)
            if tau > 0.0 and not sSs >= tau * n_Su:
                status = UpdateStatus.FALLBACK
            elif n_Su == 0.0:  # S_c u = 0: the term is dropped
                dS = c[:, None] * w
            elif not abs(sSs) > eps * n_Su:
                return J, UpdateStatus.DEGENERATE
            else:
                dS = c[:, None] * w - Su[:, None] * (Su / sSs)
    if dS is None:  # the PSB step of the core
        dS, w = _sym2(rc, uh) - float(rc.dot(uh)) * (uh[:, None] * uh), uh
    if step != 1.0:
        dS, w = step * dS, step * w
    J_new = J + frame.Q.dot(M + dS)
    if r_perp is not None:
        J_new += r_perp[:, None] * w
    if not _all_finite(J_new):
        return J, UpdateStatus.NONFINITE
    return J_new, status


def _quasi_newton(kind, J, u, y, step, eps, u_min, Q, full_output, tau):
    """``sr1`` / ``dfp`` / ``bfgs`` on unchecked input: checks, the guard, one step."""
    _check_step(step)
    _check_tau(tau)
    J, u, y = check_shapes(J, u, y)
    with np.errstate(all="ignore"):
        frame = _frame_of(J, Q)
        pair, status = unit_pair(u, y, u_min)
        if pair is None:
            J_new = J
        else:
            J_new, status = quasi_newton_step(kind, J, pair, frame, step=step, eps=eps, tau=tau)
    return (J_new, status) if full_output else J_new


def sr1(
    J: np.ndarray,
    u: np.ndarray,
    y: np.ndarray,
    *,
    step: float = 1.0,
    eps: float = DEFAULT_EPS,
    u_min: float = DEFAULT_U_MIN,
    Q: np.ndarray | None = None,
    tau: float = 0.0,
    full_output: bool = False,
):
    """Symmetric rank-one update (paper eq. 5) for a rectangular J in the frame Q.

    Shapes: J (p, q), u (q,), y (p,), Q (p, q) partial isometry (default: polar factor of
    J) -> J_new (p, q). With the notation of the module docstring (S, S_c, c, r_c = Q^T r,
    r_perp = (I - Q Q^T) r)::

        J_new = J_pre + step * ( Q r_c r_c^T / (r_c^T u) + r_perp u^T / (u^T u) )

    Textbook SR1 (Nocedal & Wright eq. 6.24), ``B + r r^T / (r^T s)``, is the only symmetric
    rank-one secant update of a self-adjoint B. Here it is applied to the symmetric core
    ``S_c`` in the frame Q with the pair ``(u, c)``, ``c = Q^T y + mu (I - Q^T Q) u``; the
    part of the residual outside range(Q), where no symmetry exists, gets Broyden's least
    change ``r_perp u^T / (u^T u)`` (SR1 is "R1 made symmetric where symmetry means
    something"). With ``Q = I`` and symmetric J (p = q) this is exactly textbook SR1.
    Skip rule (Nocedal & Wright eq. 6.26): ``|r_c^T u| <= eps |r_c| |u|``.
    """
    return _quasi_newton("sr1", J, u, y, step, eps, u_min, Q, full_output, tau)


def dfp(
    J: np.ndarray,
    u: np.ndarray,
    y: np.ndarray,
    *,
    step: float = 1.0,
    eps: float = DEFAULT_EPS,
    u_min: float = DEFAULT_U_MIN,
    Q: np.ndarray | None = None,
    tau: float = 0.0,
    full_output: bool = False,
):
    """Davidon-Fletcher-Powell rank-two update (paper eq. 7) for a rectangular J in frame Q.

    Shapes: J (p, q), u (q,), y (p,), Q (p, q) (default: polar factor of J) -> (p, q)::

        dS = (r_c c^T + c r_c^T) / (c^T u) - (r_c^T u) c c^T / (c^T u)^2
        J_new = J_pre + step * ( Q dS + r_perp c^T / (c^T u) )

    Textbook DFP (Nocedal & Wright eq. 6.13) is, in residual form,
    ``B + (r y^T + y r^T)/(y^T s) - (r^T s) y y^T/(y^T s)^2``: the least change of a
    symmetric B in the norm ``|W^-T (B' - B) W^-1|_F`` with ``W^T W s = y`` (Dennis & Moré
    1977, Sec. 7; Dennis & Schnabel 1983, Sec. 9.2), i.e. the Powell symmetrisation of
    ``B + r y^T / (y^T s)``. Here ``dS`` is exactly that update of the core ``S_c`` with
    the pair ``(u, c)``. Outside range(Q) there is no symmetry constraint, and the least
    change in the same weighted norm is the rank-one ``r_perp (M u)^T / (u^T M u)`` with
    ``M u = c`` (Dennis & Schnabel 1983, Sec. 8.1). With ``Q = I`` and symmetric J this is
    exactly textbook DFP. Skip rule: ``|c^T u| <= eps |c| |u|`` (the sign of the curvature
    ``c^T u`` is not enforced).
    """
    return _quasi_newton("dfp", J, u, y, step, eps, u_min, Q, full_output, tau)


def bfgs(
    J: np.ndarray,
    u: np.ndarray,
    y: np.ndarray,
    *,
    step: float = 1.0,
    eps: float = DEFAULT_EPS,
    u_min: float = DEFAULT_U_MIN,
    Q: np.ndarray | None = None,
    tau: float = 0.0,
    full_output: bool = False,
):
    """Broyden-Fletcher-Goldfarb-Shanno rank-two update (paper eq. 6) for rectangular J.

    Shapes: J (p, q), u (q,), y (p,), Q (p, q) (default: polar factor of J) -> (p, q)::

        dS = - (S_c u)(S_c u)^T / (u^T S_c u) + c c^T / (c^T u)
        J_new = J_pre + step * ( Q dS + r_perp c^T / (c^T u) )

    Textbook BFGS (Nocedal & Wright eq. 6.19), ``B - B s s^T B / (s^T B s) + y y^T / (y^T s)``,
    is DFP's least-change update applied to the inverse (Dennis & Moré 1977). ``dS`` is
    exactly textbook BFGS of the core ``S_c`` with the pair ``(u, c)``; outside range(Q) the
    same weighted least change as DFP. With ``Q = I`` and symmetric J this is exactly
    textbook BFGS. Skip rules: ``|c^T u| <= eps |c| |u|`` and
    ``|u^T S_c u| <= eps |S_c u| |u|`` (the term is dropped when ``S_c u = 0``).
    """
    return _quasi_newton("bfgs", J, u, y, step, eps, u_min, Q, full_output, tau)


# ----------------------------------------------------------------------------- textbook


def _square(B, s, y):
    B, s, y = check_shapes(B, s, y)
    if B.shape[0] != B.shape[1]:
        raise ValueError(f"textbook forms need a square B, got shape {B.shape}")
    return B, s, y


def textbook_sr1(B: np.ndarray, s: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Textbook SR1, ``B + (y - Bs)(y - Bs)^T / ((y - Bs)^T s)`` (N&W eq. 6.24). B (n, n).

    Reference for tests only: no guards.
    """
    B, s, y = _square(B, s, y)
    r = y - B @ s
    return B + np.outer(r, r) / (r @ s)


def textbook_dfp(B: np.ndarray, s: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Textbook DFP, ``(I - g y s^T) B (I - g s y^T) + g y y^T``, ``g = 1/(y^T s)`` (N&W 6.13).

    Reference for tests only: no guards.
    """
    B, s, y = _square(B, s, y)
    g = 1.0 / (y @ s)
    n = B.shape[0]
    L = np.eye(n) - g * np.outer(y, s)
    return L @ B @ L.T + g * np.outer(y, y)


def textbook_psb(B: np.ndarray, s: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Textbook PSB (Powell symmetric Broyden; Dennis & Moré 1977, eq. 7.6)::

        B + (r s^T + s r^T) / (s^T s) - (r^T s) s s^T / (s^T s)^2,   r = y - B s

    the least change of a symmetric B in the Frobenius norm with ``B_new s = y``. B (n, n).
    Reference for tests only: no guards.
    """
    B, s, y = _square(B, s, y)
    r = y - B @ s
    ss = s @ s
    return B + (np.outer(r, s) + np.outer(s, r)) / ss - (r @ s) * np.outer(s, s) / ss**2


def textbook_bfgs(B: np.ndarray, s: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Textbook BFGS, ``B - B s s^T B / (s^T B s) + y y^T / (y^T s)`` (N&W eq. 6.19).

    Reference for tests only: no guards.
    """
    B, s, y = _square(B, s, y)
    Bs = B @ s
    return B - np.outer(Bs, Bs) / (s @ Bs) + np.outer(y, y) / (y @ s)


# ----------------------------------------------------------------------------- paper


def _paper(J, u, y, compute, full_output):
    J, u, y = check_shapes(J, u, y)
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
        return _result(J, J, UpdateStatus.NONFINITE, full_output)
    with np.errstate(all="ignore"):
        try:
            J_new = compute(J, u, y)
        except np.linalg.LinAlgError:
            return _result(J, J, UpdateStatus.NONFINITE, full_output)
    return _result(J, J_new, UpdateStatus.UPDATED, full_output)


def _pinv(A: np.ndarray) -> np.ndarray:
    """MATLAB's ``pinv``: singular values below ``max(size(A)) * eps * sigma_max`` count as
    zero (as ``np.linalg.pinv(A, rcond=max(A.shape) * eps)``, which it equals to rounding,
    tested; LAPACK gesdd directly, without NumPy's per-call overhead)."""
    A = np.atleast_2d(np.asarray(A, dtype=float))
    m, n = A.shape
    if m == 1 and n == 1:  # the scalar pinv of r1_paper
        a = float(A[0, 0])
        return np.array([[1.0 / a if a != 0.0 else 0.0]])
    if not np.isfinite(A).all():
        raise np.linalg.LinAlgError("pinv of a matrix with NaN or inf entries")
    U, sv, Vt, info = _lapack.dgesdd(A, compute_uv=1, full_matrices=0)
    if info != 0:
        return np.linalg.pinv(A, rcond=max(A.shape) * _EPS_MACH)
    cutoff = max(A.shape) * _EPS_MACH * (float(sv[0]) if sv.size else 0.0)
    keep = sv > cutoff
    if not keep.any():
        return np.zeros((n, m))
    return (Vt[keep].T / sv[keep]) @ U[:, keep].T


def _pinv_outer(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``pinv(a b^T)`` (n, m) of the outer product of ``a`` (m,) and ``b`` (n,), in closed
    form: ``b a^T / (|a|^2 |b|^2)``, or 0 when ``a b^T = 0``. MATLAB's ``pinv`` (and
    :func:`_pinv`) give the same to rounding for every non-zero outer product, whose one
    singular value ``|a| |b|`` is always above the tolerance (tested): the paper-literal
    forms below are written with ``pinv`` of outer products, and this computes it without an
    SVD."""
    na, nb = _norm(a), _norm(b)
    s = na * nb
    if s == 0.0:
        return np.zeros((b.shape[0], a.shape[0]))
    return (b / (nb * s))[:, None] * (a / na)


def r1_paper(J: np.ndarray, u: np.ndarray, y: np.ndarray, *, full_output: bool = False):
    """Paper eq. 4 as in the authors' code: ``J + (y - J u) u^T pinv(u^T u)``.

    J (p, q), u (q,), y (p,). Equal to ``r1`` for ``u != 0``; ``u = 0`` gives ``pinv(0) = 0``
    and J unchanged. No thresholds.
    """

    def f(J, u, y):
        r = y - J @ u
        return J + np.outer(r, u) * _pinv(u @ u)[0, 0]

    return _paper(J, u, y, f, full_output)


def sr1_paper(J: np.ndarray, u: np.ndarray, y: np.ndarray, *, full_output: bool = False):
    """Paper eq. 5 as in the authors' code: ``J + r r^T pinv(u r^T)``, r = y - J u.

    J (p, q), u (q,), y (p,); ``r r^T`` is (p, p), ``pinv(u r^T)`` (p, q). Because
    ``pinv(u r^T) = r u^T / (|u|^2 |r|^2)`` this equals R1: ``J + r u^T / |u|^2``.
    """

    def f(J, u, y):
        r = y - J @ u
        return J + np.outer(r, r) @ _pinv_outer(u, r)  # pinv(u r^T)

    return _paper(J, u, y, f, full_output)


def dfp_paper(J: np.ndarray, u: np.ndarray, y: np.ndarray, *, full_output: bool = False):
    """Paper eq. 7 as in the authors' code, r = y - J u::

        J + (r y^T + y r^T) pinv(u y^T) - (y^T y) / norm(u y^T) * r u^T

    J (p, q), u (q,), y (p,); ``norm`` is the matrix 2-norm (MATLAB's ``norm``), ``|u||y|``.
    Expanding the pinv: ``J + r u^T/|u|^2 + (r.y) y u^T/(|u|^2 |y|^2) - (|y|/|u|) r u^T``,
    which does NOT satisfy ``J_new u = y``. ``u y^T = 0`` gives 0/0 in the last term: then
    the update is skipped (``skipped_nonfinite``).
    """

    def f(J, u, y):
        r = y - J @ u
        first = (np.outer(r, y) + np.outer(y, r)) @ _pinv_outer(u, y)  # pinv(u y^T)
        # norm(u y^T) = |u| |y| (the 2-norm of an outer product; no SVD needed)
        return J + first - (y @ y) / (_norm(u) * _norm(y)) * np.outer(r, u)

    return _paper(J, u, y, f, full_output)


def bfgs_paper(J: np.ndarray, u: np.ndarray, y: np.ndarray, *, full_output: bool = False):
    """Paper eq. 6 as in the authors' code::

        J - (J u u^T J^T) pinv(u u^T J^T) + (y y^T) pinv(u y^T)

    J (p, q), u (q,), y (p,). Both pinv terms collapse (``pinv(a b^T) = b a^T/(|a|^2|b|^2)``)
    to ``-J u u^T/|u|^2 + y u^T/|u|^2``: this equals R1.
    """

    def f(J, u, y):
        Ju = J @ u
        return (
            J - np.outer(Ju, Ju) @ _pinv_outer(u, Ju) + np.outer(y, y) @ _pinv_outer(u, y)
        )

    return _paper(J, u, y, f, full_output)


# ----------------------------------------------------------------------------- RLS


def rls(
    J: np.ndarray,
    P: np.ndarray,
    u: np.ndarray,
    y: np.ndarray,
    *,
    forgetting: float = 0.99,
    p_min: float = 0.0,
    p_max: float = 1e9,
    u_min: float = DEFAULT_U_MIN,
    full_output: bool = False,
):
    """Recursive least squares with exponential forgetting, all rows of J at once.

        k = P u / (lambda + u^T P u)                  (gain, (q,))
        J_new = J + (y - J u) k^T
        P_new = clip((P - k (P u)^T) / lambda, [p_min, p_max])

    Shapes: J (p, q), P (q, q) SPD covariance, u (q,), y (p,) -> ``(J_new, P_new)``.
    J_new minimises ``sum_i lambda^(k-i) |y_i - J u_i|^2`` (+ the prior ``P_0 = delta I``)
    (Ljung & Söderström 1983; Åström & Wittenmark, Adaptive Control, Sec. 2.2). The secant
    condition holds only in the limit: ``y - J_new u = lambda / (lambda + u^T P u) (y - J u)``
    exactly, so the residual never grows.

    Wind-up: with ``lambda < 1`` and moves that do not excite every direction, P grows like
    ``lambda^-k`` in the unexcited ones. After each update P is symmetrised and its
    eigenvalues are clipped to ``[p_min, p_max]`` (bounded-covariance RLS); moves with
    ``|u| < u_min`` are skipped without forgetting. Non-finite intermediates skip the update.
    ``full_output=True`` returns ``(J_new, P_new, UpdateStatus)``.
    """
    if not (0.0 < forgetting <= 1.0):
        raise ValueError(f"forgetting must be in (0, 1], got {forgetting}")
    J, u, y = check_shapes(J, u, y)
    q = J.shape[1]
    P = np.asarray(P, dtype=float)
    if P.shape != (q, q):
        raise ValueError(f"P must have shape (q, q) = ({q}, {q}), got {P.shape}")

    def out(Jn, Pn, status):
        return (Jn, Pn, status) if full_output else (Jn, Pn)

    with np.errstate(all="ignore"):
        un = _norm(u)
        finite_y = float(y @ y) < _INF or np.isfinite(y).all()
    if not (math.isfinite(un) and finite_y):
        return out(J, P, UpdateStatus.NONFINITE)
    if un < u_min or un == 0.0:
        return out(J, P, UpdateStatus.SMALL_U)
    with np.errstate(all="ignore"):
        r = y - J @ u
        Pu = P @ u
        den = forgetting + float(u @ Pu)
        k = Pu / den
        J_new = J + r[:, None] * k  # = np.outer(r, k)
        P_new = (P - k[:, None] * Pu) / forgetting
        P_new = 0.5 * (P_new + P_new.T)
        # a finite sum means finite entries (inf and NaN propagate)
        finite = math.isfinite(den + float(J_new.sum()) + float(P_new.sum()))
    if not finite:
        return out(J, P, UpdateStatus.NONFINITE)
    # clip the eigenvalues of P to [p_min, p_max]; skipped (no eigendecomposition) when P is
    # already inside: lambda_max <= trace(P) <= p_max, and for p_min = 0 a successful
    # Cholesky factorisation shows P > 0 (the usual case; the clip would change nothing)
    if not (p_min == 0.0 and float(np.trace(P_new)) <= p_max
            and _lapack.dpotrf(P_new, lower=1, clean=0)[1] == 0):
        w, V = np.linalg.eigh(P_new)
        P_new = (V * np.clip(w, p_min, p_max)) @ V.T
    return out(J_new, P_new, UpdateStatus.UPDATED)
