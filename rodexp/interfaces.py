"""One Protocol per plugin kind, the small records passed between them, and a base class.

Symbols, used the same way across the code base:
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
class DistanceLimit:
    """``r_min <= |d + M u| <= r_max``: a distance that a step u (q,) changes, such as the
    distance between the two grippers (never overstretch the rod, never collide).

    M: (2, q) how u changes the vector d: (2,) between the two points. Not linear in u: a
    solver uses :meth:`rows` (a linear inner approximation for steps whose change ``M u`` is
    at most ``t`` long) and checks the exact limit with :meth:`violation`.
    """

    M: np.ndarray
    d: np.ndarray
    r_max: float
    r_min: float = 0.0
    name: str = "distance"

    @property
    def dist(self) -> float:
        return float(np.hypot(self.d[0], self.d[1]))

    def rows(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(A (k, q), b (k,)) with A u <= b implying the limit for every u with |M u| <= t:
        ``n^T M u <= sqrt(r_max^2 - t^2) - |d|`` (the change along n = d / |d| that keeps
        the far side of the disk, whatever the change across) and, with ``r_min > 0``,
        ``-n^T M u <= |d| - r_min`` (|d + M u| >= n^T (d + M u))."""
        dist = self.dist
        if dist == 0.0:
            return np.zeros((0, self.M.shape[1])), np.zeros(0)
        n = (self.d / dist) @ self.M
        r_max = self.r_max * (1.0 - 1e-9)  # a hair inside: the step may end on the row
        b_max = float(np.sqrt(max(r_max**2 - t * t, 0.0))) - dist
        if self.r_min > 0.0:
            return np.vstack([n, -n]), np.array([b_max, dist - self.r_min])
        return n[None, :], np.array([b_max])

    def violation(self, u: np.ndarray) -> float:
        """How far ``u`` takes the distance outside [r_min, r_max] (0 inside)."""
        e = self.d + self.M @ u
        r = float(np.hypot(e[0], e[1]))
        return max(r - self.r_max, self.r_min - r, 0.0)


@dataclass
class StepConstraints:
    """The limits on the next increment u (q,) at the current pose r: ``lower <= u <= upper``
    (the workspace box and the angle range, exact), ``A u <= b`` (further linear limits,
    named in ``names``), and ``distances`` (:class:`DistanceLimit`: exact, not linear).
    ``max_step`` (q,): the per-step limits of the loop that built them.

    :meth:`linear` gives every limit as linear rows for a QP; the distance rows are inner
    approximations valid for steps whose change of the distance vector is at most ``t``
    (default: the largest that ``max_step`` allows), and :meth:`violation` is exact
    (``rodexp.qp.solve_within`` checks every step it returns with it).
    """

    lower: np.ndarray
    upper: np.ndarray
    A: np.ndarray
    b: np.ndarray
    max_step: np.ndarray
    names: tuple[str, ...] = ()
    distances: tuple[DistanceLimit, ...] = ()

    def reach(self, lim: DistanceLimit) -> float:
        """The largest change of ``lim``'s vector that one step within max_step makes."""
        t = np.abs(lim.M) @ self.max_step
        return float(np.hypot(t[0], t[1]))

    def linear(self, t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """All limits but the box as ``A u <= b``: the rows, then each distance's rows
        for steps changing its vector by at most ``t`` (None: :meth:`reach`)."""
        A, b = [self.A.reshape(-1, self.lower.size)], [self.b.reshape(-1)]
        for lim in self.distances:
            Ak, bk = lim.rows(self.reach(lim) if t is None else t)
            A.append(Ak)
            b.append(bk)
        return np.concatenate(A, axis=0), np.concatenate(b)

    @property
    def zero_feasible(self) -> bool:
        """Whether u = 0 (staying put) keeps every limit."""
        return bool(np.all(self.lower <= 0.0) and np.all(self.upper >= 0.0)
                    and np.all(self.b >= 0.0)
                    and all(lim.r_min <= lim.dist <= lim.r_max for lim in self.distances))

    def violation(self, u: np.ndarray) -> float:
        """Largest violation of any limit by ``u`` (0 when feasible); exact."""
        u = np.asarray(u, dtype=float)
        parts = [self.lower - u, u - self.upper]
        if self.A.size:
            parts.append(self.A @ u - self.b)
        worst = max(float(np.concatenate(parts).max()), 0.0)
        for lim in self.distances:
            worst = max(worst, lim.violation(u))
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
        for lim in self.distances:
            dist = lim.dist
            if dist == 0.0:
                continue
            along = float((lim.d / dist) @ (lim.M @ u))
            reach = self.reach(lim)
            if along > 0 and lim.r_max - dist <= reach:
                out.append(f"{lim.name}_max")
            elif along < 0 and dist - lim.r_min <= reach and lim.r_min > 0:
                out.append(f"{lim.name}_min")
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


# -- optional abilities of a backend ---------------------------------------------------------
# A backend needs only :class:`Backend`. What else the loop and the tasks use is declared here,
# one small protocol per ability, and asked for with ``isinstance(backend, Ability)`` (never
# with getattr / hasattr). ``tests/contracts/test_backend_contract.py`` checks that every
# registered backend that declares an ability (passes the isinstance test) carries it out.


@runtime_checkable
class ConstrainedBackend(Protocol):
    """A backend that states its limits (optional ability; the loop uses it when present):
    ``step_constraints(max_step (q,)) -> StepConstraints`` at the current pose."""

    def step_constraints(self, max_step: np.ndarray) -> StepConstraints: ...


@runtime_checkable
class AngularDofs(Protocol):
    """A backend that says which DOFs are angles: ``dof_is_angular`` (q,) bool, True for a
    rotation (rad), False for a translation (m). Without it every DOF counts as linear."""

    dof_is_angular: np.ndarray


@runtime_checkable
class KnownRodLength(Protocol):
    """A backend that knows the rod's length ``rod_length_m`` (m; the unit of relative
    tolerances and of the sampled targets' scale)."""

    rod_length_m: float


@runtime_checkable
class SamplingBackend(Protocol):
    """A backend that draws random feasible poses: ``sample_r(rng) -> r (q,)`` within its
    workspace and limits (the targets of random motions, datasets and target shapes)."""

    def sample_r(self, rng: np.random.Generator) -> np.ndarray: ...


@runtime_checkable
class MovingBackend(Protocol):
    """A backend that moves to a pose: ``move_to(r_target (q,), max_steps=None) ->
    Observation``, quasi-statically in increments within its step limits (at most
    ``max_steps`` of them); the observation's ``r`` is where it arrived."""

    def move_to(self, r_target: np.ndarray, max_steps: int | None = None) -> Observation: ...


@runtime_checkable
class WatchdogBackend(Protocol):
    """A backend with a watchdog: ``report_lost(reason)`` stops the motion and refuses any
    further one until reset (the loop calls it when the rod is lost from view)."""

    def report_lost(self, reason: str = ...) -> None: ...


@runtime_checkable
class SimulatorTruth(Protocol):
    """A simulator that exposes its truth, for datasets, diagnosis and the finite-difference
    oracle (never for a controller): ``ends_from_r(r (q,)) -> (2, 3)`` end poses
    ((x0, y0, theta0), (x1, y1, theta1)) of the pose r, and ``equilibrium(ends (2, 3)) ->
    (N, 2)`` the stable centerline (m) for those ends, without changing the state."""

    def ends_from_r(self, r: np.ndarray) -> np.ndarray: ...

    def equilibrium(self, ends: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class RecordingBackend(Protocol):
    """A backend that keeps what it saw: ``set_record_dir(path)`` records its frames, poses
    and commands there (the UR5 cell, real or simulated)."""

    def set_record_dir(self, path: Any) -> None: ...


@runtime_checkable
class PeriodLimitedBackend(Protocol):
    """A backend whose own limits cap each control period: ``step_limit`` (q,) the largest
    step per DOF that it lets through in one period (e.g. speed limit x period, m / rad)."""

    step_limit: np.ndarray


def angular_mask(backend: Any) -> np.ndarray:
    """(q,) bool: which DOFs of ``backend`` are angles (:class:`AngularDofs`; all False, i.e.
    linear, for a backend that does not say)."""
    if isinstance(backend, AngularDofs):
        return np.asarray(backend.dof_is_angular, dtype=bool)
    return np.zeros(int(backend.q), dtype=bool)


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
