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


@dataclass
class StepConstraints:
    """The limits on the next increment u (q,) at the current pose r, linearised:
    ``lower <= u <= upper`` and ``A u <= b`` (one row per limit, named in ``names``).

    ``lower``/``upper`` come from the workspace box and the angle range (exact: they are
    linear); the rows from limits that are not (the end distance: never overstretch the rod,
    never let the grippers collide), written as inner approximations that hold for every
    increment within ``max_step`` (q,) per DOF, the step limits they were built for. The
    current pose is feasible when ``lower <= 0 <= upper`` and ``b >= 0``; then every
    feasible u stays feasible when scaled down (the set is convex and contains 0).
    """

    lower: np.ndarray
    upper: np.ndarray
    A: np.ndarray
    b: np.ndarray
    max_step: np.ndarray
    names: tuple[str, ...] = ()

    def violation(self, u: np.ndarray) -> float:
        """Largest violation of any limit by ``u`` (0 when feasible)."""
        u = np.asarray(u, dtype=float)
        worst = max(float(np.max(self.lower - u, initial=0.0)),
                    float(np.max(u - self.upper, initial=0.0)))
        if self.A.size:
            worst = max(worst, float(np.max(self.A @ u - self.b, initial=0.0)))
        return worst

    def binding(self, u: np.ndarray) -> tuple[str, ...]:
        """The limits that stop ``u``: within one step of the current pose (slack at most
        what one maximal step can use up) and pushed towards by ``u``. Used by the
        diagnosis ("limit-bound"), not by the control."""
        u = np.asarray(u, dtype=float)
        out = []
        for i in range(u.size):
            if u[i] > 0 and self.upper[i] <= self.max_step[i]:
                out.append(f"upper[{i}]")
            elif u[i] < 0 and self.lower[i] >= -self.max_step[i]:
                out.append(f"lower[{i}]")
        for k in range(self.b.size):
            reach = float(np.abs(self.A[k]) @ self.max_step)
            if self.A[k] @ u > 0 and self.b[k] <= reach:
                out.append(self.names[k] if k < len(self.names) else f"row[{k}]")
        return tuple(out)


@dataclass
class ShapeLibrary:
    """Shapes with the gripper poses that produced them: what a planner works from.

    C: (M, N, 2) centerlines in the loop's units (metres in the direct path, pixels with a
    camera); R: (M, q) the grasped DOFs of each shape; S: (M, p) their features (the run's
    features plugin; filled in before ``Planner.fit``); segment: (M,) ints, samples with the
    same id were recorded in this order along one continuous motion (a roadmap may join
    consecutive samples of a segment); r_start: (q,) the pose the recording started from;
    dof_scale: (q,) the per-step limits, used to measure distances between poses in steps.
    """

    C: np.ndarray
    R: np.ndarray
    S: np.ndarray
    segment: np.ndarray
    r_start: np.ndarray
    dof_scale: np.ndarray

    def __len__(self) -> int:
        return int(self.R.shape[0])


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
    """``command(s, s*, J) -> u (q,)``. A controller whose class sets
    ``accepts_constraints = True`` is called as ``command(s, s*, J, constraints=c)`` with the
    backend's :class:`StepConstraints` (or None) and keeps the limits itself; for any other
    the backend clips what would leave its feasible set."""

    def command(self, s: np.ndarray, s_star: np.ndarray, J: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class ConstrainedBackend(Protocol):
    """A backend that states its limits (optional ability; the loop uses it when present)."""

    def step_constraints(self, max_step: np.ndarray) -> StepConstraints: ...


@runtime_checkable
class Planner(Protocol):
    """The global layer above the local servo (DESIGN.md: kind ``planner``, ``none`` keeps
    the paper's local-only servo).

    ``fit(library) -> self``; ``plan(s_star, c_star, r, s, c) -> W (K, q)``: waypoints in r
    from the current pose ``r`` (with its features ``s`` and centerline ``c``) towards an
    estimate of the pose that makes the target ``c_star`` (features ``s_star``), the last
    row being that estimate; K = 0: no plan, the local servo starts at once. A planner never
    sees the true target pose.
    """

    def fit(self, library: ShapeLibrary) -> Planner: ...

    def plan(self, s_star: np.ndarray, c_star: np.ndarray, r: np.ndarray, s: np.ndarray,
             c: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class Task(Protocol):
    def run(self, ctx: Any) -> dict[str, float]: ...
