"""The stateful shell shared by every estimator plugin: reset, update, J, bookkeeping.

The contract (DESIGN.md): ``reset(J0)``, ``update(u, y) -> J`` (the new estimate, also kept),
property ``J``. Besides, every estimator counts ``n_updates`` (calls of ``update`` since the
last reset), ``n_skipped`` (those that left J unchanged because the data were degenerate)
and keeps ``last_status`` (an :class:`UpdateStatus`, None before the first update).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rodexp.interfaces import Plugin
from rodexp.plugins.estimators.updates import UpdateStatus, check_shapes

_SKIPPED = frozenset(s for s in UpdateStatus if s.skipped)


class EstimatorBase(Plugin):
    """Base of the estimator plugins; subclasses implement ``_step(J, u, y) -> (J, status)``.

    ``paper_literal`` marks the paper-literal forms, which need not reduce the residual.
    """

    paper_literal: bool = False
    _finite_steps: bool = False
    """True when ``_step`` always returns a finite float array of J's shape that nothing
    else holds (J itself or a new array: the update rules' guarantee), so that ``update``
    neither copies nor re-checks it."""

    def __init__(self, cfg: Any = None, **params: Any) -> None:
        super().__init__(cfg, **params)
        validate = getattr(self.cfg, "validate", None)
        if callable(validate):
            validate()
        self.J_: np.ndarray | None = None
        self._J_checked: np.ndarray | None = None  # J_ when known finite, float, 2-D
        self.n_updates = 0
        self.n_skipped = 0
        self.last_status: UpdateStatus | None = None

    # -- contract -------------------------------------------------------------------------
    def reset(self, J0: np.ndarray) -> None:
        """Start from the estimate ``J0: (p, q)`` (copied); clears the counters."""
        J0 = np.array(J0, dtype=float, copy=True)
        if J0.ndim != 2 or 0 in J0.shape:
            raise ValueError(f"J0 must be a non-empty 2-D array (p, q), got shape {J0.shape}")
        if not np.all(np.isfinite(J0)):
            raise ValueError("J0 must be finite, got NaN or inf entries")
        self.J_ = self._J_checked = J0
        self.n_updates = 0
        self.n_skipped = 0
        self.last_status = None
        self._reset_state(J0)

    def update(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Update with the move ``u: (q,)`` and the feature change ``y: (p,)``; return J (p, q)."""
        if self.J_ is None:
            raise RuntimeError(
                f"{type(self).__name__}.update() called before reset(J0): "
                "give the estimator an initial Jacobian first"
            )
        J = self.J_
        if J is self._J_checked:
            # J_ is our own finite float copy: only u and y need checking
            u = np.asarray(u, dtype=float)
            y = np.asarray(y, dtype=float)
            p, q = J.shape
            if u.shape != (q,) or y.shape != (p,):
                check_shapes(J, u, y)  # raises the usual ValueError
        else:
            J, u, y = check_shapes(J, u, y)
        J_new, status = self._step(J, u, y)
        self.n_updates += 1
        if status in _SKIPPED:
            self.n_skipped += 1
        self.last_status = status
        if self._finite_steps:
            # the update rules return J itself (kept as it is) or a new array: no copy
            self.J_ = self._J_checked = J_new
        else:
            J_new = np.array(J_new, dtype=float, copy=True)
            self.J_ = J_new
            if J_new.shape == J.shape and np.isfinite(J_new).all():
                self._J_checked = J_new
        return J_new.copy()

    @property
    def J(self) -> np.ndarray:
        """The current estimate (p, q), a copy; RuntimeError before ``reset``."""
        if self.J_ is None:
            raise RuntimeError(f"{type(self).__name__}.J read before reset(J0)")
        return self.J_.copy()

    # -- for subclasses -------------------------------------------------------------------
    def _reset_state(self, J0: np.ndarray) -> None:
        """Reset any state beyond J (e.g. a covariance)."""

    def _step(self, J: np.ndarray, u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, UpdateStatus]:
        raise NotImplementedError
