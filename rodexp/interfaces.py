"""One Protocol per plugin kind, the small records passed between them, and a base class.

Symbols, used the same way across the code base (NOTES.md):
  c  centerline, (N, 2) points or its flattening (2N,)
  s  shape feature, (p,)
  r  grasped degrees of freedom (gripper poses), (q,)
  u  a motion of the grasped DOFs, u = r_k - r_{k-1}, (q,)
  y  the feature change it caused, y = s_k - s_{k-1}, (p,)
  J  deformation Jacobian estimate, (p, q), y ~ J u
  e  feature error, e = s* - s, (p,)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np


class RodexpError(Exception):
    """Base class of rodexp's own errors."""


class ObservationError(RodexpError):
    """A frame or centerline that cannot be used (empty, wrong shape, NaN, ...)."""


class InfeasibleCommandError(RodexpError):
    """A command the backend cannot carry out (rod overstretched, outside the workspace)."""


class SolverError(RodexpError):
    """A numerical solve (rod equilibrium, controller) that did not converge."""


@dataclass
class Observation:
    """What a backend returns after ``reset`` or ``apply``.

    r: (q,) grasped DOFs after the motion.
    centerline: (N, 2) in metres where the backend knows it (the simulator), else None.
    image: (H, W, 3) uint8 BGR frame where the backend has a camera, else None.
    info: backend-specific extras (e.g. ``clamped`` when a command was clipped).
    """

    r: np.ndarray
    centerline: np.ndarray | None = None
    image: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)


class Plugin:
    """Base class of built-in plugins.

    ``Config`` is the parameter schema (a dataclass). ``__init__`` only stores the config
    (``self.cfg``); what is learned or built later ends in ``_``, as in scikit-learn.
    ``registry.create`` passes a validated ``Config`` instance; direct construction may pass
    keyword parameters instead, which are validated the same way.
    """

    @dataclass
    class Config:
        pass

    plugin_name: str = ""

    def __init__(self, cfg: Any = None, **params: Any) -> None:
        if cfg is None:
            from rodexp.registry import build_config

            cfg = build_config(self.Config, params, where=type(self).__name__)
        elif params:
            cfg = dataclasses.replace(cfg, **params)
        self.cfg = cfg

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.cfg!r})"


@runtime_checkable
class Backend(Protocol):
    q: int

    def reset(self, seed: int | None = None) -> Observation: ...

    def apply(self, u: np.ndarray) -> Observation: ...

    def close(self) -> None: ...


@runtime_checkable
class CenterlineExtractor(Protocol):
    def extract(self, image: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class Features(Protocol):
    def fit(self, C: np.ndarray) -> Features: ...

    def encode(self, C: np.ndarray) -> np.ndarray: ...

    def decode(self, S: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class Estimator(Protocol):
    def reset(self, J0: np.ndarray) -> None: ...

    def update(self, u: np.ndarray, y: np.ndarray) -> np.ndarray: ...

    @property
    def J(self) -> np.ndarray: ...


@runtime_checkable
class Controller(Protocol):
    def command(self, s: np.ndarray, s_star: np.ndarray, J: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class Task(Protocol):
    def run(self, ctx: Any) -> dict[str, float]: ...
