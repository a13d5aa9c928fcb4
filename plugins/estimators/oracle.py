"""The ``oracle`` estimator: the true deformation Jacobian by finite differences.

J[:, i] = (f(c(r + h e_i)) - f(c(r - h e_i))) / (2 h), with c(r) the simulator's static
centerline for grasped DOFs r (``SimBackend.equilibrium``) and f the features encoder.
At a pose on the stretch limit (the QP controller keeps the end distance up to it exactly),
one of r +- h e_i can be out of the rod's reach: that column is the one-sided difference
from r towards the side that is not; neither side reachable is an InfeasibleCommandError
naming the DOF.

It is the reference no online estimator can beat: it measures how much of T1/T2 is due to
estimating J rather than to the rod's nonlinearity over one step. It needs the simulator:
the servo loop calls ``bind(backend, features)`` before ``reset``; without a backend that
offers ``equilibrium`` and ``ends_from_r`` it fails with a clear error. The (u, y) passed to
``update`` are ignored except for their shapes; J is evaluated at the backend's current pose
(after the move), so the a-priori J used for T2 is the true Jacobian at the previous pose.

The centerline used is the simulator's (metres), so with a rendered camera the oracle's
features are those of the true centerline, not of the extracted one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rodexp.interfaces import InfeasibleCommandError, SimulatorTruth
from rodexp.plugins.estimators.base import EstimatorBase
from rodexp.plugins.estimators.updates import UpdateStatus


@dataclass
class OracleConfig:
    """h_m / h_rad: finite-difference half-steps along linear / angular DOFs."""

    h_m: float = 1e-4
    h_rad: float = 1e-3

    def validate(self) -> None:
        if self.h_m <= 0 or self.h_rad <= 0:
            raise ValueError(f"h_m and h_rad must be > 0, got {self.h_m}, {self.h_rad}")


class Oracle(EstimatorBase):
    """True Jacobian by central finite differences through the simulator (sim only)."""

    Config = OracleConfig
    needs_backend = True

    def __init__(self, cfg: Any = None, **params: Any) -> None:
        super().__init__(cfg, **params)
        self.backend_: Any = None
        self.features_: Any = None

    def bind(self, backend: Any, features: Any) -> None:
        if not isinstance(backend, SimulatorTruth):
            raise TypeError(
                f"estimator 'oracle' needs the simulator backend (equilibrium, ends_from_r); "
                f"got {type(backend).__name__}"
            )
        self.backend_ = backend
        self.features_ = features

    def jacobian(self) -> np.ndarray:
        """The finite-difference Jacobian (p, q) at the backend's current pose."""
        if self.backend_ is None:
            raise RuntimeError(
                "estimator 'oracle' is not bound to a simulator: call bind(backend, features)"
            )
        b = self.backend_
        r = np.asarray(b.r, dtype=float)
        is_ang = np.asarray(b.dof_is_angular, dtype=bool)
        h = np.where(is_ang, self.cfg.h_rad, self.cfg.h_m)
        cols = []
        s_0 = None
        for i in range(r.size):
            d = np.zeros_like(r)
            d[i] = h[i]
            s_p, s_m = self._try_encode(b, r + d), self._try_encode(b, r - d)
            if s_p is not None and s_m is not None:
                cols.append((s_p - s_m) / (2 * h[i]))
                continue
            if s_p is None and s_m is None:
                raise InfeasibleCommandError(
                    f"estimator 'oracle': neither r + h nor r - h along "
                    f"{b.dof_names[i]} (h = {h[i]:g}) is within the rod's reach at r = "
                    f"{np.round(r, 6).tolist()}")
            if s_0 is None:
                s_0 = self._encode(b.equilibrium(b.ends_from_r(r)))
            cols.append((s_p - s_0) / h[i] if s_p is not None else (s_0 - s_m) / h[i])
        return np.stack(cols, axis=1)

    def _try_encode(self, b: Any, r: np.ndarray) -> np.ndarray | None:
        """Features of the equilibrium at ``r``; None where the ends are out of reach."""
        try:
            return self._encode(b.equilibrium(b.ends_from_r(r)))
        except InfeasibleCommandError:
            return None

    def _encode(self, c: np.ndarray) -> np.ndarray:
        return np.asarray(self.features_.encode(np.asarray(c).reshape(1, -1))).reshape(-1)

    def reset(self, J0: np.ndarray) -> None:
        super().reset(J0)
        if self.backend_ is not None:
            self.J_ = self.jacobian()

    def _step(self, J: np.ndarray, u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, Any]:
        return self.jacobian(), UpdateStatus.EXACT
