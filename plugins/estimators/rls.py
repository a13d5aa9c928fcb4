"""Recursive least squares estimator with forgetting and bounded covariance (``rls``).

See :func:`rodexp.plugins.estimators.updates.rls` for the formulas.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rodexp.plugins.estimators import updates
from rodexp.plugins.estimators.base import EstimatorBase

__all__ = ["RLS"]


class RLS(EstimatorBase):
    """RLS on all rows of J at once; covariance ``P_ (q, q)`` starts at ``delta * I``.

    The residual shrinks by ``lambda / (lambda + u^T P u)`` per update (not exactly secant).
    """

    _finite_steps = True

    @dataclass
    class Config:
        """forgetting: lambda in (0, 1], 1 = no forgetting.
        delta: initial covariance P0 = delta * I, in 1 / (units of u)^2; large = trust J0 little.
        p_min, p_max: bounds on the eigenvalues of P (anti-wind-up), 0 <= p_min <= delta <= p_max.
        u_min: moves with |u| < u_min are skipped (no forgetting either).
        """

        forgetting: float = 0.99
        delta: float = 1e6
        p_min: float = 0.0
        p_max: float = 1e9
        u_min: float = updates.DEFAULT_U_MIN

        def validate(self) -> None:
            if not (0.0 < self.forgetting <= 1.0):
                raise ValueError(f"forgetting must be in (0, 1], got {self.forgetting}")
            if not (self.delta > 0.0 and np.isfinite(self.delta)):
                raise ValueError(f"delta must be a positive finite number, got {self.delta}")
            if not (0.0 <= self.p_min <= self.delta <= self.p_max):
                raise ValueError(
                    "need 0 <= p_min <= delta <= p_max, got "
                    f"p_min={self.p_min}, delta={self.delta}, p_max={self.p_max}"
                )
            if not (self.u_min >= 0.0):
                raise ValueError(f"u_min must be >= 0, got {self.u_min}")

    def _reset_state(self, J0: np.ndarray) -> None:
        self.P_ = self.cfg.delta * np.eye(J0.shape[1])

    def _step(self, J, u, y):
        c = self.cfg
        J_new, self.P_, status = updates.rls(
            J,
            self.P_,
            u,
            y,
            forgetting=c.forgetting,
            p_min=c.p_min,
            p_max=c.p_max,
            u_min=c.u_min,
            full_output=True,
        )
        return J_new, status
