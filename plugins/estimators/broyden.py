"""Broyden-class estimators (paper eq. 4-7): R1, SR1, DFP, BFGS and their paper-literal forms.

Thin stateful plugins around the pure rules in :mod:`rodexp.plugins.estimators.updates`,
whose docstrings give the formulas and the comparison behind them. Registered as estimators
``r1``, ``sr1``, ``dfp``, ``bfgs`` (well-defined rectangular secant updates: R1, and
SR1 / DFP / BFGS of the symmetric core in the frame of a companion R1 estimate, with a PSB
safeguard ``tau``) and ``r1_paper``, ``sr1_paper``, ``dfp_paper``, ``bfgs_paper`` (eq. 4-7
with pinv as in the authors' MATLAB code). ``sr1``, ``dfp``, ``bfgs`` with ``tau=0`` are the
previous design, kept for the side-by-side comparison.

A step is ``update()`` -> ``_step()`` (the guard ``updates.unit_pair``, the frame, e.g.
``updates.polar_frame`` of the companion) -> the rule (``updates.r1_step`` or
``updates.quasi_newton_step``), where the formulas are written.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rodexp.plugins.estimators import updates
from rodexp.plugins.estimators.base import EstimatorBase
from rodexp.plugins.estimators.updates import UpdateStatus

__all__ = ["R1", "SR1", "DFP", "BFGS", "R1Paper", "SR1Paper", "DFPPaper", "BFGSPaper"]

FRAMES = ("learned", "polar", "identity")


@dataclass
class SecantConfig:
    """step: J_new = J + step * dJ, in (0, 1] (1 = exact secant condition J_new u = y).
    eps: relative threshold of the denominator test |v^T u| <= eps |v| |u| (skip).
    u_min: moves with |u| < u_min (units of u: m, rad) are skipped.
    """

    step: float = 1.0
    eps: float = updates.DEFAULT_EPS
    u_min: float = updates.DEFAULT_U_MIN

    def validate(self) -> None:
        if not (0.0 < self.step <= 1.0):
            raise ValueError(f"step must be in (0, 1], got {self.step}")
        if not (0.0 <= self.eps < 1.0):
            raise ValueError(f"eps must be in [0, 1), got {self.eps}")
        if not (self.u_min >= 0.0):
            raise ValueError(f"u_min must be >= 0, got {self.u_min}")


@dataclass
class QuasiNewtonConfig(SecantConfig):
    """frame: the identification Q of feature and DOF space (``updates`` module docstring):
    ``learned`` (default): Q = polar factor of a companion R1 estimate fed the same data;
    ``polar``: Q = polar factor of the current J (textbook for SPD J, but the frame never
    moves: cannot learn a Jacobian whose frame differs from J0's); ``identity``: Q = I
    (p = q only; the literal textbook formulas, which keep a symmetric J symmetric).
    tau: the safeguard, in [0, 1): a step whose pair fails the method's cosine test at tau
    is a PSB step of the core (status ``updated_psb``; ``updates`` module docstring, "Which
    rectangular forms, and why"). 0 = no safeguard: the previous design, and the literal
    textbook rule in the frame. Defaults: SR1 0.1, DFP and BFGS 0.8.
    """

    frame: str = "learned"
    tau: float = 0.0

    def validate(self) -> None:
        super().validate()
        if not (0.0 <= self.tau < 1.0):
            raise ValueError(f"tau must be in [0, 1), got {self.tau}")
        if self.frame not in FRAMES:
            raise ValueError(f"frame must be one of {', '.join(FRAMES)}, got {self.frame!r}")


class R1(EstimatorBase):
    """Broyden's good rank-one update, ``J + step (y - J u) u^T / (u^T u)`` (eq. 4)."""

    _finite_steps = True

    Config = SecantConfig

    def _step(self, J, u, y):
        c = self.cfg
        with np.errstate(all="ignore"):
            pair, status = updates.unit_pair(u, y, c.u_min)  # J, u, y checked by update()
            return (J, status) if pair is None else updates.r1_step(J, pair, c.step)


class _QuasiNewton(EstimatorBase):
    """SR1 / DFP / BFGS in a frame Q; with ``frame='learned'`` the companion R1 estimate is
    ``A_`` (p, q), started at J0 and updated with every pair before J."""

    _finite_steps = True

    Config = QuasiNewtonConfig
    _kind = "sr1"  # the rule of ``updates.quasi_newton_step``

    def _reset_state(self, J0: np.ndarray) -> None:
        p, q = J0.shape
        if self.cfg.frame == "identity" and p != q:
            raise ValueError(
                f"frame 'identity' needs a square J (p = q), got p = {p}, q = {q}; "
                "use frame 'learned' or 'polar'"
            )
        self.A_ = J0.copy()

    def _step(self, J, u, y):
        """The guard, the frame, one step of the rule (``updates.quasi_newton_step``)."""
        c = self.cfg
        with np.errstate(all="ignore"):
            pair, status = updates.unit_pair(u, y, c.u_min)
            if pair is None:
                return J, status
            if c.frame == "learned":  # the companion R1 estimate A_ and its polar frame
                self.A_, _ = updates.r1_step(self.A_, pair)
                frame = updates.polar_frame(self.A_)
            elif c.frame == "polar":
                frame = updates.polar_frame(J)
            else:
                frame = updates.identity_frame(J.shape[0])
            return updates.quasi_newton_step(self._kind, J, pair, frame, step=c.step,
                                             eps=c.eps, tau=c.tau)


@dataclass
class SR1Config(QuasiNewtonConfig):
    tau: float = 0.1


@dataclass
class RankTwoConfig(QuasiNewtonConfig):
    tau: float = 0.8


class SR1(_QuasiNewton):
    """Symmetric rank-one update for rectangular J (eq. 5), see ``updates.sr1``."""

    Config = SR1Config

    _kind = "sr1"


class DFP(_QuasiNewton):
    """DFP rank-two update for rectangular J (eq. 7), see ``updates.dfp``."""

    Config = RankTwoConfig

    _kind = "dfp"


class BFGS(_QuasiNewton):
    """BFGS rank-two update for rectangular J (eq. 6), see ``updates.bfgs``."""

    Config = RankTwoConfig

    _kind = "bfgs"


class _Paper(EstimatorBase):
    """Paper-literal forms take no parameters: the printed formula, pinv for division."""

    _finite_steps = True

    paper_literal = True
    _rule = staticmethod(updates.r1_paper)

    def _step(self, J, u, y) -> tuple[np.ndarray, UpdateStatus]:
        return type(self)._rule(J, u, y, full_output=True)


class R1Paper(_Paper):
    """Paper eq. 4 as coded by the authors (equals R1), see ``updates.r1_paper``."""

    _rule = staticmethod(updates.r1_paper)


class SR1Paper(_Paper):
    """Paper eq. 5 with pinv (numerically R1), see ``updates.sr1_paper``."""

    _rule = staticmethod(updates.sr1_paper)


class DFPPaper(_Paper):
    """Paper eq. 7 with pinv (violates the secant condition), see ``updates.dfp_paper``."""

    _rule = staticmethod(updates.dfp_paper)


class BFGSPaper(_Paper):
    """Paper eq. 6 with pinv (numerically R1), see ``updates.bfgs_paper``."""

    _rule = staticmethod(updates.bfgs_paper)
