"""Arms behind one interface: the ur_rtde wrapper, a simulated arm, dry-run and replay.

Every arm offers the subset of ur_rtde's API the backend uses, with ur_rtde's names and
argument order (so the simulated arm exercises exactly the calls a real arm gets):

* ``speedL(xd, acceleration, time)``: tool speed (vx, vy, vz, wx, wy, wz) in the arm's base
  frame (m/s, rad/s); non-blocking, the motion lasts ``time`` seconds (0: until the next
  command);
* ``getActualTCPPose() -> [x, y, z, rx, ry, rz]`` (base frame, rotation vector);
* ``speedStop(a)``: decelerate and stop; ``stopScript()``: end the control script;
* ``close()``: disconnect (not part of ur_rtde's RTDEControlInterface; idempotent).

Also here: the clocks (wall time for the real cell, a virtual clock for the simulated one)
and the planar map between the cell frame (x, y, theta of a gripper) and a TCP pose in the
arm's base frame: ``p_base = R(phi) p_cell + t`` with ``cell_to_base = (tx, ty, phi)``, and
``theta_cell = yaw_base(tool) + theta_offset - phi`` where yaw is the tool's rotation about
the base z axis (the tool pointing down).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any, Protocol

import numpy as np

from rodexp.interfaces import RodexpError

__all__ = [
    "Arm",
    "Clock",
    "SimClock",
    "PlanarFrame",
    "URRTDEArm",
    "SimulatedArm",
    "DryRunArm",
    "ReplayArm",
    "ReplayExhausted",
    "UR_RTDE_HINT",
]

UR_RTDE_HINT = (
    "the real UR5 cell needs the optional package ur_rtde: pip install 'rodexp[ur5]' "
    "(or pip install ur_rtde)"
)


class ReplayExhausted(RodexpError):
    """A replay arm or camera ran past the end of its recording."""


# ---------------------------------------------------------------------------- clocks
class Clock:
    """Wall time (monotonic) for the real cell."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, dt: float) -> None:
        if dt > 0:
            time.sleep(dt)

    def sleep_until(self, t: float) -> None:
        self.sleep(t - self.now())


class SimClock(Clock):
    """Virtual time for the simulated cell: ``sleep`` advances it instantly."""

    def __init__(self, t0: float = 0.0) -> None:
        self.t = float(t0)
        self._lock = threading.Lock()

    def now(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        if dt > 0:
            with self._lock:
                self.t += float(dt)


# ---------------------------------------------------------------------------- frames
def _rotz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotvec_to_matrix(rv) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.asarray(rv, dtype=float).reshape(3, 1))[0]


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.asarray(R, dtype=float))[0].reshape(3)


TOOL_DOWN = np.diag([1.0, -1.0, -1.0])  # Rx(pi): tool z axis pointing down


class PlanarFrame:
    """Cell frame <-> one arm's base frame (planar: rotation phi about z, translation)."""

    def __init__(self, cell_to_base, theta_offset_rad: float = 0.0) -> None:
        tx, ty, phi = (float(v) for v in cell_to_base)
        self.t = np.array([tx, ty])
        self.phi = phi
        c, s = math.cos(phi), math.sin(phi)
        self.R = np.array([[c, -s], [s, c]])
        self.theta_offset = float(theta_offset_rad)

    def velocity_to_base(self, v_cell) -> list[float]:
        """(vx, vy, omega) in the cell frame -> ur_rtde speed vector in the base frame."""
        v = np.asarray(v_cell, dtype=float)
        vb = self.R @ v[:2]
        return [float(vb[0]), float(vb[1]), 0.0, 0.0, 0.0, float(v[2])]

    def pose_to_cell(self, tcp, theta_ref: float | None = None) -> tuple[np.ndarray, float]:
        """TCP pose [x, y, z, rx, ry, rz] -> ((x, y, theta) in the cell frame, z). The angle
        is unwrapped to the branch nearest ``theta_ref`` (angles are not wrapped)."""
        tcp = np.asarray(tcp, dtype=float)
        p = self.R.T @ (tcp[:2] - self.t)
        M = rotvec_to_matrix(tcp[3:6])
        yaw = math.atan2(M[1, 0], M[0, 0])
        theta = yaw + self.theta_offset - self.phi
        if theta_ref is not None:
            theta += 2 * math.pi * round((theta_ref - theta) / (2 * math.pi))
        return np.array([p[0], p[1], theta]), float(tcp[2])

    def cell_to_pose(self, xyt, z: float) -> list[float]:
        """(x, y, theta) in the cell frame and a height -> TCP pose with the tool down."""
        x, y, th = (float(v) for v in xyt)
        pb = self.R @ np.array([x, y]) + self.t
        yaw = th - self.theta_offset + self.phi
        rv = matrix_to_rotvec(_rotz(yaw) @ TOOL_DOWN)
        return [float(pb[0]), float(pb[1]), float(z), *(float(v) for v in rv)]


# ---------------------------------------------------------------------------- arms
class Arm(Protocol):
    def speedL(self, xd: list[float], acceleration: float = 0.25, time: float = 0.0) -> bool: ...

    def getActualTCPPose(self) -> list[float]: ...

    def speedStop(self, a: float = 10.0) -> bool: ...

    def stopScript(self) -> None: ...

    def close(self) -> None: ...


class URRTDEArm:
    """One real UR arm through ur_rtde (imported here, only when a real cell is used).

    ``control=False`` opens only the receive interface (dry runs: no control script is
    uploaded, so this process cannot move the arm at all).
    """

    def __init__(self, ip: str, frequency: float = -1.0, control: bool = True) -> None:
        if not ip:
            raise RodexpError("ur5 backend: arm IP address is empty (set backend.arms.N.ip)")
        try:
            import rtde_receive
            if control:
                import rtde_control
        except ImportError as exc:
            raise RodexpError(f"{UR_RTDE_HINT} ({exc})") from None
        self.ip = ip
        self._recv = self._ctrl = None
        try:
            self._recv = rtde_receive.RTDEReceiveInterface(ip, frequency)
            if control:
                self._ctrl = rtde_control.RTDEControlInterface(ip, frequency)
        except RuntimeError as exc:
            self.close()
            raise RodexpError(
                f"cannot connect to the UR arm at {ip} (RTDE, port 30004): {exc}. Is the "
                "robot (or URSim) on, reachable, and in remote control mode?"
            ) from exc

    def speedL(self, xd, acceleration=0.25, time=0.0):
        if self._ctrl is None:
            raise RodexpError(f"arm {self.ip}: opened without control (dry run)")
        return self._ctrl.speedL(list(map(float, xd)), float(acceleration), float(time))

    def getActualTCPPose(self):
        return list(self._recv.getActualTCPPose())

    def speedStop(self, a=10.0):
        return True if self._ctrl is None else self._ctrl.speedStop(float(a))

    def stopScript(self):
        if self._ctrl is not None:
            self._ctrl.stopScript()

    def close(self):
        for iface in (self._ctrl, self._recv):
            if iface is not None:
                try:
                    iface.disconnect()
                except Exception:  # noqa: BLE001 - closing is best effort
                    pass
        self._ctrl = self._recv = None


class SimulatedArm:
    """An arm that integrates its commanded tool speed over (virtual) time.

    Same methods as :class:`URRTDEArm`. ``speedL(xd, a, t)`` takes effect after
    ``latency_s`` and lasts ``t`` seconds (0: until the next command or ``speedStop``);
    acceleration is not modelled. ``getActualTCPPose`` adds Gaussian noise
    (``noise_m`` on x, y, z; ``noise_rad`` on the yaw). Every call is recorded in ``calls``
    as ``(name, args, time)``; ``n_speedL`` / ``n_speedStop`` count them.
    """

    def __init__(self, pose, clock: Clock, latency_s: float = 0.0, noise_m: float = 0.0,
                 noise_rad: float = 0.0, rng: np.random.Generator | None = None) -> None:
        pose = np.asarray(pose, dtype=float)
        self.clock = clock
        self.p = pose[:3].copy()
        self.M = rotvec_to_matrix(pose[3:6])
        self.latency_s = float(latency_s)
        self.noise_m = float(noise_m)
        self.noise_rad = float(noise_rad)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._segments: list[list[Any]] = []  # [t_start, t_end, v (6,)]
        self._t = clock.now()
        self.calls: list[tuple[str, tuple, float]] = []
        self.script_running = True

    @property
    def n_speedL(self) -> int:
        return sum(1 for c in self.calls if c[0] == "speedL")

    @property
    def n_speedStop(self) -> int:
        return sum(1 for c in self.calls if c[0] == "speedStop")

    def _advance(self) -> None:
        now = self.clock.now()
        for t0, t1, v in self._segments:
            a, b = max(t0, self._t), min(t1, now)
            if b > a:
                dt = b - a
                self.p = self.p + v[:3] * dt
                w = v[3:] * dt
                if np.any(w != 0):
                    self.M = rotvec_to_matrix(w) @ self.M
        self._segments = [s for s in self._segments if s[1] > now]
        self._t = now

    def _truncate(self, t_end: float) -> None:
        for s in self._segments:
            s[1] = min(s[1], t_end)
        self._segments = [s for s in self._segments if s[1] > s[0]]

    def speedL(self, xd, acceleration=0.25, time=0.0):
        xd = np.asarray(xd, dtype=float)
        self.calls.append(("speedL", (xd.tolist(), float(acceleration), float(time)),
                           self.clock.now()))
        if xd.shape != (6,) or not np.all(np.isfinite(xd)):
            raise ValueError(f"SimulatedArm.speedL: bad speed vector {xd}")
        if not self.script_running:
            return False
        self._advance()
        start = self.clock.now() + self.latency_s
        self._truncate(start)
        end = start + float(time) if time > 0 else math.inf
        self._segments.append([start, end, xd])
        return True

    def speedStop(self, a=10.0):
        self.calls.append(("speedStop", (float(a),), self.clock.now()))
        self._advance()
        self._truncate(self.clock.now() + self.latency_s)
        return True

    def stopScript(self):
        self.calls.append(("stopScript", (), self.clock.now()))
        self._advance()
        self._truncate(self.clock.now())
        self.script_running = False

    def true_pose(self) -> list[float]:
        self._advance()
        return [*self.p.tolist(), *matrix_to_rotvec(self.M).tolist()]

    def getActualTCPPose(self):
        pose = np.array(self.true_pose())
        if self.noise_m > 0:
            pose[:3] += self.rng.normal(0.0, self.noise_m, 3)
        if self.noise_rad > 0:
            M = rotvec_to_matrix([0, 0, self.rng.normal(0.0, self.noise_rad)]) @ self.M
            pose[3:] = matrix_to_rotvec(M)
        return pose.tolist()

    @property
    def is_moving(self) -> bool:
        self._advance()
        return any(np.any(s[2] != 0) for s in self._segments)

    def close(self):
        self.calls.append(("close", (), self.clock.now()))


class _LoggedMotion:
    """Motion commands are only logged (``log``), never sent: the part that a dry-run arm and
    a replayed arm share."""

    log: list[tuple[str, tuple]]

    def speedL(self, xd, acceleration=0.25, time=0.0):
        self.log.append(("speedL", (list(map(float, xd)), float(acceleration), float(time))))
        return True

    def speedStop(self, a=10.0):
        self.log.append(("speedStop", (float(a),)))
        return True

    def stopScript(self):
        self.log.append(("stopScript", ()))


class DryRunArm(_LoggedMotion):
    """Wraps an arm: poses are read, motion commands are only logged (``log``), never sent."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.log: list[tuple[str, tuple]] = []

    def getActualTCPPose(self):
        return self.inner.getActualTCPPose()

    def close(self):
        self.inner.close()


class ReplayArm(_LoggedMotion):
    """Replays recorded TCP poses: each ``getActualTCPPose`` returns the next one.

    Motion commands are logged and ignored. Past the end: :class:`ReplayExhausted`.
    """

    def __init__(self, poses) -> None:
        self.poses = [list(map(float, p)) for p in poses]
        self.i = 0
        self.log: list[tuple[str, tuple]] = []

    def getActualTCPPose(self):
        if self.i >= len(self.poses):
            raise ReplayExhausted(f"replay arm: all {len(self.poses)} recorded poses used")
        pose = self.poses[self.i]
        self.i += 1
        return list(pose)

    def close(self):
        pass
