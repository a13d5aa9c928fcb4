"""The one place where every motion command of the ``ur5`` backend is checked.

Nothing reaches an arm without passing :class:`SafetyLayer`:

* ``check_command(u, r)`` before any motion: shape, finiteness, per-DOF velocity saturation
  (``u / period`` clipped to ``max_linear_speed_mps`` / ``max_angular_speed_radps``), the
  per-arm workspace box and the gripper-distance rule (never overstretch the rod, never let
  the grippers collide) on the commanded pose;
* ``check_pose(r, z)`` after a motion: the measured pose is still inside the box (plus a
  margin), the grippers are not too far apart, the TCP height has not drifted;
* ``check_frame(frame, now)``: the watchdog on the camera -- a missing (None) or black frame
  means the rod (or the camera) is lost, a frame older than ``max_frame_age_s`` is stale;
* ``report_lost()``: the caller (task, loop callback, operator) says the rod is lost: the
  arms stop at once and the layer latches; until ``clear_lost()`` (or the backend's
  ``reset``) only zero commands (observe, hold) are accepted.

Every violation stops both arms first (``stop`` callback: ``speedStop`` on each arm), then
raises: :class:`~rodexp.interfaces.InfeasibleCommandError` for a command outside the box or
overstretching the rod (the servo loop ends that target), :class:`SafetyError` (or a
subclass) for watchdog trips. A non-finite or wrongly shaped command raises an error that is
both a SafetyError and a ValueError.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from rodexp.interfaces import (
    DistanceLimit,
    InfeasibleCommandError,
    RodexpError,
    StepConstraints,
)
from rodexp.limits import clamp_on_segment, saturate_to

__all__ = [
    "SafetyError",
    "NonFiniteCommandError",
    "BadCommandShapeError",
    "StaleFrameError",
    "RodLostError",
    "PoseOutOfBoundsError",
    "TerminatedError",
    "SafetyLimits",
    "SafetyLayer",
]


class SafetyError(RodexpError):
    """A watchdog trip of the ur5 backend; both arms were stopped before it was raised."""


class NonFiniteCommandError(SafetyError, ValueError):
    """A command containing NaN or inf (never sent to an arm)."""


class BadCommandShapeError(SafetyError, ValueError):
    """A command of the wrong shape (never sent to an arm)."""


class StaleFrameError(SafetyError):
    """The newest camera frame is older than ``max_frame_age_s``."""


class RodLostError(SafetyError):
    """No usable frame (None or black), or ``report_lost()`` was called."""


class PoseOutOfBoundsError(SafetyError):
    """A measured arm pose outside the workspace box, overstretching, or drifting in z."""


class TerminatedError(SafetyError):
    """SIGTERM arrived during a motion."""


@dataclass
class SafetyLimits:
    """Limits in the cell frame. ``boxes``: per arm (xmin, xmax, ymin, ymax, thmin, thmax).

    No defaults here: ``UR5Backend`` builds it from ``UR5Config`` (the one source of the
    values, and of their meaning), by field name."""

    period_s: float
    max_linear_speed_mps: float
    max_angular_speed_radps: float
    boxes: np.ndarray  # (2, 6)
    max_gripper_distance_m: float
    min_gripper_distance_m: float
    saturation: str  # clip | scale
    on_infeasible: str  # raise | clamp
    pose_margin_m: float
    pose_margin_rad: float
    max_z_drift_m: float
    max_frame_age_s: float
    black_level: float

    @property
    def is_angular(self) -> np.ndarray:
        return np.array([False, False, True, False, False, True])

    @property
    def max_speed(self) -> np.ndarray:
        return np.where(self.is_angular, self.max_angular_speed_radps, self.max_linear_speed_mps)

    @property
    def low(self) -> np.ndarray:
        return self.boxes[:, [0, 2, 4]].reshape(-1)

    @property
    def high(self) -> np.ndarray:
        return self.boxes[:, [1, 3, 5]].reshape(-1)


DOF_NAMES = ("x0", "y0", "theta0", "x1", "y1", "theta1")


def gripper_distance(r: np.ndarray) -> float:
    return float(math.hypot(r[3] - r[0], r[4] - r[1]))


class SafetyLayer:
    """See the module docstring. ``stop()`` must stop both arms (and never raise)."""

    def __init__(self, limits: SafetyLimits, stop: Callable[[str], None]) -> None:
        self.limits = limits
        self._stop = stop
        self.lost_ = False
        self.n_trips_ = 0
        self.last_trip_: str = ""

    # ------------------------------------------------------------------ trips
    def trip(self, exc: BaseException) -> BaseException:
        """Stop both arms, remember why, return ``exc`` for the caller to raise."""
        self.n_trips_ += 1
        self.last_trip_ = f"{type(exc).__name__}: {exc}"
        self._stop(self.last_trip_)
        exc.arms_stopped = True  # the backend's guard need not stop them again
        return exc

    def report_lost(self, reason: str = "reported by the caller") -> None:
        """The rod is lost: stop both arms now and refuse motion until ``clear_lost()``."""
        self.lost_ = True
        self.trip(RodLostError(f"rod lost ({reason})"))

    def clear_lost(self) -> None:
        self.lost_ = False

    # ------------------------------------------------------------------ geometry
    def violation(self, r: np.ndarray, margin: bool = False) -> str | None:
        """None when pose ``r`` (6,) is inside the boxes and the distance rules, else why."""
        lim = self.limits
        ml = lim.pose_margin_m if margin else 0.0
        ma = lim.pose_margin_rad if margin else 0.0
        pad = np.where(lim.is_angular, ma, ml) + 1e-12
        for i in range(6):
            if r[i] < lim.low[i] - pad[i] or r[i] > lim.high[i] + pad[i]:
                unit = "rad" if lim.is_angular[i] else "m"
                return (
                    f"{DOF_NAMES[i]} = {r[i]:.4g} {unit} is outside the workspace box "
                    f"[{lim.low[i]:.4g}, {lim.high[i]:.4g}] {unit} of arm {i // 3}"
                )
        d = gripper_distance(r)
        if d > lim.max_gripper_distance_m + ml + 1e-12:
            return (
                f"grippers {d:.4g} m apart: the rod would be overstretched (max "
                f"{lim.max_gripper_distance_m:.4g} m)"
            )
        if d < lim.min_gripper_distance_m - ml - 1e-12:
            return f"grippers {d:.4g} m apart: closer than {lim.min_gripper_distance_m:.4g} m"
        return None

    def _clamp(self, r0: np.ndarray, r1: np.ndarray) -> np.ndarray:
        """Largest feasible point on the segment r0 -> clip(r1) (the feasible set of the box
        and the max-distance rule is convex)."""
        return clamp_on_segment(r0, r1, self.limits.low, self.limits.high,
                                lambda r: self.violation(r) is None)

    def step_constraints(self, r: np.ndarray, max_step: np.ndarray) -> StepConstraints:
        """The rules as limits of the next increment u from pose ``r`` (see
        :class:`~rodexp.interfaces.StepConstraints`): the boxes as bounds; the gripper
        distance ``min_gripper_distance_m <= |p1 - p0| <= max_gripper_distance_m`` as an
        exact :class:`~rodexp.interfaces.DistanceLimit`. ``max_step`` is capped at this
        layer's own speed x period."""
        lim = self.limits
        r = np.asarray(r, dtype=float)
        step = np.minimum(np.asarray(max_step, dtype=float), lim.max_speed * lim.period_s)
        M = np.array([[-1.0, 0, 0, 1, 0, 0], [0, -1.0, 0, 0, 1, 0]])
        dist = DistanceLimit(M, r[[3, 4]] - r[[0, 1]], lim.max_gripper_distance_m,
                             lim.min_gripper_distance_m, name="gripper_distance")
        return StepConstraints(lim.low - r, lim.high - r, np.zeros((0, 6)), np.zeros(0), step,
                               distances=(dist,))

    # ------------------------------------------------------------------ commands
    def saturate(self, u: np.ndarray, mode: str | None = None) -> tuple[np.ndarray, bool]:
        """Limit the increment so that |u_i| / period <= max speed of DOF i (``scale`` or
        ``clip``, default ``limits.saturation``; :func:`rodexp.limits.saturate_to`, with a
        relative slack of 1e-12 so that a command exactly at the limit passes)."""
        lim = self.limits
        return saturate_to(u, lim.max_speed * lim.period_s, mode or lim.saturation,
                           slack=1e-12)

    def check_command(self, u: Any, r: np.ndarray, saturation: str | None = None
                      ) -> tuple[np.ndarray, dict[str, Any]]:
        """The increment to send for command ``u`` from the current pose ``r``.

        Returns ``(u_safe, info)``; ``info``: ``saturated``, ``clamped`` (box clamp with
        ``on_infeasible=clamp``), ``u_commanded``. Raises after stopping the arms.
        """
        try:
            u = np.asarray(u, dtype=float)
        except (TypeError, ValueError) as exc:
            raise self.trip(NonFiniteCommandError(f"command is not numeric: {exc}")) from None
        if u.shape != (6,):
            raise self.trip(BadCommandShapeError(
                f"command must have shape (q,) = (6,), got shape {u.shape}"))
        if not np.all(np.isfinite(u)):
            raise self.trip(NonFiniteCommandError(
                f"command is not finite: u = {u.tolist()}; nothing was sent"))
        info: dict[str, Any] = {"u_commanded": u.copy(), "saturated": False, "clamped": False}
        if self.lost_ and np.any(u != 0):
            raise self.trip(RodLostError(
                "rod reported lost: motion refused until clear_lost() or reset()"))
        u_sat, info["saturated"] = self.saturate(u, saturation)
        target = r + u_sat
        msg = self.violation(target)
        if msg is not None:
            if self.limits.on_infeasible == "clamp":
                target = self._clamp(r, target)
                u_sat = target - r
                info["clamped"] = True
            else:
                raise self.trip(InfeasibleCommandError(msg))
        return u_sat, info

    def check_target(self, r_target: Any) -> np.ndarray:
        """A move_to goal: finite, shape (6,), feasible (else stop + raise / clamp)."""
        r_target = np.asarray(r_target, dtype=float)
        if r_target.shape != (6,):
            raise self.trip(BadCommandShapeError(
                f"r_target must have shape (6,), got shape {r_target.shape}"))
        if not np.all(np.isfinite(r_target)):
            raise self.trip(NonFiniteCommandError(f"r_target is not finite: {r_target}"))
        msg = self.violation(r_target)
        if msg is not None:
            raise self.trip(InfeasibleCommandError(f"move_to target: {msg}"))
        return r_target

    # ------------------------------------------------------------------ measurements
    def check_pose(self, r: np.ndarray, z_drift_m: float = 0.0) -> None:
        if not np.all(np.isfinite(r)):
            raise self.trip(PoseOutOfBoundsError(f"measured pose is not finite: {r.tolist()}"))
        msg = self.violation(r, margin=True)
        if msg is not None:
            raise self.trip(PoseOutOfBoundsError(f"measured pose: {msg}"))
        if z_drift_m > self.limits.max_z_drift_m:
            raise self.trip(PoseOutOfBoundsError(
                f"TCP height drifted by {z_drift_m:.4g} m (max {self.limits.max_z_drift_m} m)"))

    def is_black(self, image: np.ndarray) -> bool:
        small = image[::8, ::8]
        return float(small.mean()) < self.limits.black_level

    def check_frame(self, image: np.ndarray | None, stamp: float | None, now: float) -> None:
        """Watchdog on the camera: None / black frame -> RodLostError; stale -> StaleFrameError."""
        if image is None:
            raise self.trip(RodLostError("no camera frame (camera lost or end of recording)"))
        if image.size == 0 or self.is_black(image):
            raise self.trip(RodLostError(
                f"black frame (mean grey level < {self.limits.black_level}): camera covered "
                "or rod lost"))
        if stamp is None or now - stamp > self.limits.max_frame_age_s:
            age = float("inf") if stamp is None else now - stamp
            raise self.trip(StaleFrameError(
                f"newest frame is {age:.3f} s old (max {self.limits.max_frame_age_s} s)"))
