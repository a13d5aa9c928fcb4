"""The ``ur5`` backend: two UR5 arms (ur_rtde, velocity mode) and a camera, safe by construction.

r in R^6 = (x0, y0, theta0, x1, y1, theta1): the planar pose of gripper 0 and 1 in the *cell
frame* (the plane the rod lies in; the same layout as the sim's ``dual_arm``). Each arm's
commands and measurements are mapped into its base frame by a fixed planar transform
(``arms[i].cell_to_base`` = (tx, ty, phi): p_base = R(phi) p_cell + t; ``theta_offset_rad``:
rod tangent angle minus tool yaw), see ``arms.PlanarFrame``.

``apply(u)``: u is the increment of r for one control period. The safety layer checks it
(shape, finite, velocity saturation, workspace box per arm, gripper distance) and only then
it is sent as ``speedL(u / period)`` to both arms for ``control_period_s``; then both arms
are stopped (``stop_each_step``), the new pose is read back and a frame taken.
``info["u_applied"]`` is the *measured* change of r (the estimator should learn from it).

Cells (``cell``):

* ``simulated`` (default: nothing real moves unless you say ``cell=real``): the sim rod
  (``SimBackend`` layout ``dual_arm``, used for its physics ``equilibrium``) held by two
  :class:`~.arms.SimulatedArm` (same methods as the ur_rtde wrapper, integrating the
  commanded speed over virtual time) and rendered by the sim ``Camera``; the whole control
  path, safety and watchdog included, is the real cell's. ``reset`` rebuilds the cell at
  ``start_r`` (deterministic). ``obs.info["centerline_px_true"]`` is the true centerline in
  pixels, ``obs.info["centerline_m_true"]`` in metres.
* ``real``: ur_rtde (optional extra, imported only here) at ``arms[i].ip`` and
  ``cv2.VideoCapture`` on ``camera.source`` (device index, URL, video file or a folder of
  frames). ``reset`` moves the arms to ``start_r`` under the same safety rules.
* ``replay``: the arms and camera replay a recording (``replay_dir``); commands are ignored.

Observations: ``Observation(r, centerline=None, image=BGR frame, info)``; the centerline is
extracted from the image by the configured centerline plugin (pixels).

Watchdog: every motion runs inside a guard that installs SIGINT / SIGTERM handlers and stops
both arms on *any* exception (KeyboardInterrupt included) before re-raising. A stale frame,
a None or black frame (rod or camera lost), ``report_lost()``, a non-finite command or a
measured pose outside the box stop both arms and raise a ``SafetyError``; a command outside
the box or overstretching the rod raises ``InfeasibleCommandError`` (the servo loop ends that
target). ``dry_run: true`` does everything but move: speed commands are logged
(``dry_run_log``) and never reach an arm (the real cell opens only the receive interface).
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import math
import signal
import threading
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rodexp.interfaces import Observation, Plugin

from .arms import (
    Clock,
    DryRunArm,
    PlanarFrame,
    ReplayArm,
    SimClock,
    SimulatedArm,
    URRTDEArm,
)
from .camera_sources import ReplayCamera, SimulatedCamera, open_source
from .recording import Recorder
from .safety import (
    DOF_NAMES,
    SafetyLayer,
    SafetyLimits,
    TerminatedError,
    gripper_distance,
)

__all__ = ["UR5Backend", "UR5Config", "ArmConfig", "CameraSourceConfig", "SimCellConfig",
           "SimulatedCell"]


@dataclass
class ArmConfig:
    """One arm. ``box``: its workspace in the cell frame (xmin, xmax, ymin, ymax, thmin, thmax)."""

    ip: str = ""
    rtde_frequency: float = -1.0  # -1: the controller's default (500 Hz e-series, 125 Hz CB)
    cell_to_base: list[float] = field(default_factory=lambda: [0.45, 0.0, 0.0])
    theta_offset_rad: float = 0.0
    box: list[float] = field(default_factory=lambda: [-0.3, 0.28, -0.4, 0.4, -0.7, 1.7])
    sim_z_m: float = 0.3  # simulated cell: TCP height in the base frame

    def validate(self, i: int) -> None:
        if len(self.cell_to_base) != 3:
            raise ValueError(f"arms[{i}].cell_to_base must be [tx, ty, phi], got "
                             f"{self.cell_to_base}")
        b = self.box
        if len(b) != 6 or not (b[0] < b[1] and b[2] < b[3] and b[4] < b[5]):
            raise ValueError(f"arms[{i}].box must be [xmin, xmax, ymin, ymax, thmin, thmax] "
                             f"with min < max, got {b}")


def _default_arms() -> list[ArmConfig]:
    return [
        ArmConfig(cell_to_base=[0.45, 0.0, 0.0], box=[-0.3, 0.28, -0.4, 0.4, -0.7, 1.7]),
        ArmConfig(cell_to_base=[1.05, 0.0, math.pi], box=[0.32, 0.9, -0.4, 0.4, -1.7, 0.7]),
    ]


@dataclass
class CameraSourceConfig:
    """The real camera: ``source`` = device index ("0"), stream URL, video file or folder."""

    source: str = "0"
    width: int = 640
    height: int = 480
    fps: float = 30.0
    loop: bool = False  # folder source: start over at the end (else: no frame -> stop)
    px_per_m: float = 0.0  # approximate image scale on the rod's plane; 0 = unknown


@dataclass
class SimCellConfig:
    """The simulated cell: rod physics, arm imperfections, camera overrides."""

    n_points: int = 100
    stiffness: float = 1.0
    gravity_mps2: float = 0.0
    latency_s: float = 0.0  # a speed command takes effect this late
    pose_noise_m: float = 0.0  # Gaussian noise of the measured TCP position
    pose_noise_rad: float = 0.0  # ... and of its yaw
    seed: int = 0
    camera: dict[str, Any] = field(default_factory=dict)  # overrides of the sim CameraConfig


@dataclass
class UR5Config:
    cell: str = "simulated"  # simulated | real | replay
    dry_run: bool = False
    rod_length_m: float = 0.8
    control_period_s: float = 0.5
    acceleration_mps2: float = 0.25  # speedL acceleration
    stop_deceleration_mps2: float = 1.0  # speedStop deceleration
    stop_each_step: bool = True  # speedStop after every period (no motion while computing)
    settle_s: float = 0.0  # wait after stopping before the pose and frame are read
    start_r: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.5, 0.6, 0.0, -0.5])
    arms: list[ArmConfig] = field(default_factory=_default_arms)
    max_linear_speed_mps: float = 0.01
    max_angular_speed_radps: float = 0.1
    velocity_saturation: str = "clip"  # clip (per DOF) | scale (keep direction)
    max_gripper_distance_ratio: float = 0.95  # x rod length: never overstretch the rod
    min_gripper_distance_m: float = 0.05
    on_infeasible: str = "raise"  # raise | clamp
    pose_margin_m: float = 0.01  # measured pose may exceed the box by this much
    pose_margin_rad: float = 0.05
    max_z_drift_m: float = 0.01
    max_frame_age_s: float = 0.5
    frame_timeout_s: float = 1.0  # wait this long for a frame taken after the motion
    black_level: float = 5.0  # mean grey level below which a frame counts as black
    move_tol_m: float = 0.0005
    move_tol_rad: float = 0.005
    move_max_steps: int = 2000
    sample_min_distance_ratio: float = 0.3
    sample_max_distance_ratio: float = 0.9
    camera: CameraSourceConfig = field(default_factory=CameraSourceConfig)
    record_dir: str = ""
    record_frames: str = "png"  # png | video | none
    replay_dir: str = ""
    handle_signals: bool = True
    sim: SimCellConfig = field(default_factory=SimCellConfig)

    def validate(self) -> None:
        if self.cell not in ("simulated", "real", "replay"):
            raise ValueError(f"cell {self.cell!r} not in ('simulated', 'real', 'replay')")
        if len(self.arms) != 2:
            raise ValueError(f"arms must list 2 arms, got {len(self.arms)}")
        for i, a in enumerate(self.arms):
            a.validate(i)
        if len(self.start_r) != 6:
            raise ValueError(f"start_r must have 6 values, got {self.start_r}")
        positive = ("rod_length_m", "control_period_s", "acceleration_mps2",
                    "max_linear_speed_mps", "max_angular_speed_radps", "max_frame_age_s")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.max_gripper_distance_ratio < 1:
            raise ValueError("max_gripper_distance_ratio must be in (0, 1)")
        if self.velocity_saturation not in ("clip", "scale"):
            raise ValueError(f"velocity_saturation {self.velocity_saturation!r} not in "
                             "('clip', 'scale')")
        if self.on_infeasible not in ("raise", "clamp"):
            raise ValueError(f"on_infeasible {self.on_infeasible!r} not in ('raise', 'clamp')")
        if self.record_frames not in ("png", "video", "none"):
            raise ValueError(f"record_frames {self.record_frames!r} not in "
                             "('png', 'video', 'none')")
        if self.cell == "replay" and not self.replay_dir:
            raise ValueError("cell: replay needs replay_dir (a recording folder)")
        if self.move_max_steps < 1:
            raise ValueError("move_max_steps must be >= 1")


class SimulatedCell:
    """The sim rod held by two simulated arms, seen by the sim camera (see module docstring)."""

    def __init__(self, cfg: UR5Config, clock: Clock) -> None:
        from rodexp.plugins.backends.sim import SimBackend
        from rodexp.plugins.backends.sim.camera import Camera, CameraConfig

        s = cfg.sim
        start = np.asarray(cfg.start_r, dtype=float)
        self.rod = SimBackend(
            layout="dual_arm", length_m=cfg.rod_length_m, n_points=s.n_points,
            stiffness=s.stiffness, gravity_mps2=s.gravity_mps2,
            end0_start=start[:3].tolist(), end1_start=start[3:].tolist(),
            workspace_m=[-100.0, 100.0, -100.0, 100.0], theta_range_rad=1e3,
        )
        self.rod.reset()
        self.camera = Camera(CameraConfig(**dict(s.camera)))
        self.frames = [PlanarFrame(a.cell_to_base, a.theta_offset_rad) for a in cfg.arms]
        rng = np.random.default_rng(s.seed)
        self.arms = [
            SimulatedArm(f.cell_to_pose(start[3 * i:3 * i + 3], a.sim_z_m), clock,
                         latency_s=s.latency_s, noise_m=s.pose_noise_m,
                         noise_rad=s.pose_noise_rad, rng=rng)
            for i, (f, a) in enumerate(zip(self.frames, cfg.arms, strict=True))
        ]
        self._theta = [float(start[2]), float(start[5])]
        self.render_rng = np.random.default_rng(s.seed + 1)

    def true_ends(self) -> np.ndarray:
        ends = np.zeros((2, 3))
        for i, (arm, f) in enumerate(zip(self.arms, self.frames, strict=True)):
            ends[i], _ = f.pose_to_cell(arm.true_pose(), self._theta[i])
            self._theta[i] = float(ends[i, 2])
        return ends

    def observe(self) -> tuple[np.ndarray, dict[str, Any]]:
        ends = self.true_ends()
        c = self.rod.equilibrium(ends)
        img, info = self.camera.render(c, ends, self.render_rng)
        info = dict(info)
        info["centerline_m"] = c
        info["ends"] = ends
        return img, info


class UR5Backend(Plugin):
    """Dual-UR5 cell (real, simulated or replayed); see the module docstring."""

    Config = UR5Config
    observes_images = True  # the loop extracts the centerline from obs.image

    def __init__(self, cfg: Any = None, **params: Any) -> None:
        super().__init__(cfg, **params)
        c: UR5Config = self.cfg
        c.validate()
        self.q: int = 6
        self.dof_names: list[str] = list(DOF_NAMES)
        self.dof_is_angular = np.array([False, False, True, False, False, True])
        self.rod_length_m: float = float(c.rod_length_m)
        self.frames = [PlanarFrame(a.cell_to_base, a.theta_offset_rad) for a in c.arms]
        # SafetyLimits' user-facing fields come from this config by name (flat keys on
        # purpose: backend.on_infeasible means the same on sim, elastica and ur5); the rest
        # follow from the cell: the period, the arms' boxes and the rod length
        derived = {"period_s", "boxes", "max_gripper_distance_m", "saturation"}
        self.limits = SafetyLimits(
            period_s=c.control_period_s,
            boxes=np.array([a.box for a in c.arms], dtype=float),
            max_gripper_distance_m=c.max_gripper_distance_ratio * c.rod_length_m,
            saturation=c.velocity_saturation,
            **{f.name: getattr(c, f.name) for f in dataclasses.fields(SafetyLimits)
               if f.name not in derived},
        )
        self.safety = SafetyLayer(self.limits, self._stop_all)
        self.r_low, self.r_high = self.limits.low, self.limits.high
        self.px_per_m: float | None = c.camera.px_per_m or None
        self.clock: Clock = SimClock() if c.cell == "simulated" else Clock()
        self.arms_: list[Any] | None = None
        self.camera_: Any = None
        self.cell_: SimulatedCell | None = None
        self.recorder_: Recorder | None = None
        self.r_: np.ndarray | None = None
        self.z0_: np.ndarray | None = None
        self.step_ = 0
        self.dry_run_log: list[tuple[int, str, tuple]] = []
        self.stop_log: list[str] = []
        self._record_dir = c.record_dir
        self._atexit: Any = None

    # ------------------------------------------------------------------ wiring
    @property
    def sim_arms(self) -> list[SimulatedArm]:
        """The simulated cell's arms (the objects the commands finally reach)."""
        if self.cell_ is None:
            return []
        return list(self.cell_.arms)

    def _build(self) -> None:
        c: UR5Config = self.cfg
        if c.cell == "simulated":
            self.cell_ = SimulatedCell(c, self.clock)
            arms: list[Any] = list(self.cell_.arms)
            self.camera_ = SimulatedCamera(self.cell_, self.clock)
            self.px_per_m = float(self.cell_.camera.px_per_m)
        elif c.cell == "replay":
            from .recording import ReplayLog

            log = ReplayLog(c.replay_dir)
            arms = [ReplayArm(log.tcp(i)) for i in range(2)]
            log.close()
            self.camera_ = ReplayCamera(c.replay_dir, self.clock)
        else:
            arms = []
            try:
                for a in c.arms:
                    arms.append(URRTDEArm(a.ip, a.rtde_frequency, control=not c.dry_run))
                cam = c.camera
                self.camera_ = open_source(cam.source, self.clock, cam.width, cam.height,
                                           cam.fps, cam.loop)
            except BaseException:
                for a in arms:
                    for call in (a.speedStop, a.stopScript, a.close):
                        with contextlib.suppress(Exception):
                            call()
                raise
        if c.dry_run:
            arms = [DryRunArm(a) for a in arms]
        self.arms_ = arms
        if self._atexit is None:
            ref = weakref.ref(self)

            def _close_at_exit() -> None:
                b = ref()
                if b is not None:
                    b.close()

            self._atexit = _close_at_exit
            atexit.register(_close_at_exit)
        if self._record_dir and self.recorder_ is None:
            self.set_record_dir(self._record_dir)

    def set_record_dir(self, path: str | Path | None) -> None:
        """Record frames, poses and commands to ``path`` from now on (None/"" = stop)."""
        if self.recorder_ is not None:
            self.recorder_.close()
            self.recorder_ = None
        self._record_dir = str(path) if path else ""
        if self._record_dir:
            self.recorder_ = Recorder(
                self._record_dir, self.cfg.record_frames, fps=1.0 / self.cfg.control_period_s,
                meta={"config": dataclasses.asdict(self.cfg), "dof_names": self.dof_names},
            )

    def _stop_all(self, reason: str = "") -> None:
        """speedStop on both arms; never raises (a failing arm must not keep the other one
        moving)."""
        self.stop_log.append(reason)
        for arm in self.arms_ or []:
            try:
                arm.speedStop(self.cfg.stop_deceleration_mps2)
            except Exception:  # noqa: BLE001 - stopping is best effort per arm
                pass

    @contextlib.contextmanager
    def _guard(self):
        """Stops both arms on any exception (KeyboardInterrupt, SIGTERM included)."""
        installed: list[tuple[int, Any]] = []
        if self.cfg.handle_signals and threading.current_thread() is threading.main_thread():

            def _on_term(signum, frame):
                raise TerminatedError(f"signal {signum} during a motion")

            for sig, handler in ((signal.SIGINT, signal.default_int_handler),
                                 (signal.SIGTERM, _on_term)):
                try:
                    installed.append((sig, signal.signal(sig, handler)))
                except (ValueError, OSError):  # pragma: no cover - not the main thread
                    pass
        try:
            yield
        except BaseException as exc:
            if not getattr(exc, "arms_stopped", False):
                self._stop_all(f"{type(exc).__name__}: {exc}")
            raise
        finally:
            for sig, prev in installed:
                with contextlib.suppress(ValueError, OSError):
                    signal.signal(sig, prev)

    # ------------------------------------------------------------------ measurements
    def _read_r(self) -> tuple[np.ndarray, np.ndarray, list[list[float]]]:
        r = np.zeros(6)
        z = np.zeros(2)
        tcps = []
        ref = self.r_
        for i, (arm, f) in enumerate(zip(self.arms_, self.frames, strict=True)):
            tcp = list(arm.getActualTCPPose())
            tcps.append(tcp)
            th_ref = None if ref is None else float(ref[3 * i + 2])
            if th_ref is None:
                th_ref = float(self.cfg.start_r[3 * i + 2])
            r[3 * i:3 * i + 3], z[i] = f.pose_to_cell(tcp, th_ref)
        return r, z, tcps

    def _observe(self, kind: str, t_motion_end: float | None, info: dict[str, Any]
                 ) -> Observation:
        r_prev = self.r_
        r, z, tcps = self._read_r()
        if self.z0_ is None:
            self.z0_ = z.copy()
        self.r_ = r
        self.safety.check_pose(r, float(np.max(np.abs(z - self.z0_))))
        frame = self.camera_.read(t_motion_end, self.cfg.frame_timeout_s)
        info = dict(info)
        info["u_applied"] = np.zeros(6) if r_prev is None else r - r_prev
        info["gripper_distance_m"] = gripper_distance(r)
        info["t"] = self.clock.now()
        info["frame_stamp"] = frame.stamp
        info["dry_run"] = bool(self.cfg.dry_run)
        info["step"] = self.step_
        if "centerline_px" in frame.info:
            info["centerline_px_true"] = np.asarray(frame.info["centerline_px"])
            info["centerline_m_true"] = np.asarray(frame.info["centerline_m"])
            info["ends_true"] = np.asarray(frame.info["ends"])
        if frame.info.get("markers_px") is not None:
            # where gripper 0's marker is: the extractor orders the centerline from there
            info["reference_px"] = np.asarray(frame.info["markers_px"])[0]
        if self.recorder_ is not None:
            entry = {"step": self.step_, "kind": kind, "t": info["t"], "r": r, "tcp": tcps}
            for key in ("u_commanded", "u_sent", "u_applied", "saturated", "clamped", "dry_run"):
                if key in info:
                    entry[key] = info[key]
            self.recorder_.log(entry, frame.image)
        self.step_ += 1
        self.safety.check_frame(frame.image, frame.stamp, self.clock.now())
        return Observation(r=r.copy(), centerline=None, image=frame.image, info=info)

    # ------------------------------------------------------------------ motion
    def _require(self) -> None:
        if self.arms_ is None:
            raise RuntimeError("UR5Backend: call reset() before apply()/move_to()")

    def _step(self, u: Any, kind: str, saturation: str | None = None) -> Observation:
        """One control period: safety check, speedL for one period, stop, read back."""
        self._require()
        with self._guard():
            u_safe, info = self.safety.check_command(u, self.r_, saturation)
            info["u_sent"] = u_safe
            period = self.cfg.control_period_s
            t0 = self.clock.now()
            if np.any(u_safe != 0):
                v = u_safe / period
                for i, (arm, f) in enumerate(zip(self.arms_, self.frames, strict=True)):
                    xd = f.velocity_to_base(v[3 * i:3 * i + 3])
                    if self.cfg.dry_run:
                        self.dry_run_log.append((self.step_, "speedL", (xd,)))
                    arm.speedL(xd, self.cfg.acceleration_mps2, period)
            self.clock.sleep_until(t0 + period)
            if self.cfg.stop_each_step and np.any(u_safe != 0):
                for arm in self.arms_:
                    arm.speedStop(self.cfg.stop_deceleration_mps2)
            self.clock.sleep(self.cfg.settle_s)
            return self._observe(kind, t0 + period, info)

    def reset(self, seed: int | None = None) -> Observation:
        """Simulated cell: rebuilt at ``start_r`` (deterministic). Real cell: moves to
        ``start_r`` under the safety rules. Replay: the next recorded observation. Clears a
        ``report_lost`` latch. ``seed`` is reserved."""
        c: UR5Config = self.cfg
        self.safety.clear_lost()
        if c.cell == "simulated" or self.arms_ is None:
            if self.arms_ is not None:
                self._close_hardware()
            self.r_ = None
            self.z0_ = None
            self._build()
        with self._guard():
            obs = self._observe("reset", None, {"seed": seed, "clamped": False})
            if c.cell == "real":
                obs = self.move_to(np.asarray(c.start_r, dtype=float))
        return obs

    def apply(self, u: Any) -> Observation:
        """Move by ``u`` (6,) in one control period (see the module docstring).

        ``info``: ``u_applied`` (measured), ``u_commanded``, ``u_sent`` (after the safety
        layer), ``saturated``, ``clamped`` (True when the command was changed), and for the
        simulated cell ``centerline_px_true`` / ``centerline_m_true``.
        """
        obs = self._step(u, "apply")
        obs.info["clamped"] = bool(obs.info["clamped"] or obs.info["saturated"])
        return obs

    def move_to(self, r_target: Any, max_steps: int | None = None) -> Observation:
        """Incremental motion to ``r_target`` in control periods at the speed limits (the
        direction kept), every step through the safety layer. ``info["reached"]``,
        ``info["steps"]``, ``info["u_applied"]`` (total measured motion)."""
        self._require()
        with self._guard():
            r_target = np.asarray(r_target, dtype=float)
            if self.cfg.on_infeasible == "clamp" and r_target.shape == (6,) and np.all(
                    np.isfinite(r_target)) and self.safety.violation(r_target) is not None:
                r_target = self.safety._clamp(self.r_, r_target)
            r_target = self.safety.check_target(r_target)
            r_start = self.r_.copy()
            tol = np.where(self.dof_is_angular, self.cfg.move_tol_rad, self.cfg.move_tol_m)
            n = self.cfg.move_max_steps if max_steps is None else int(max_steps)
            obs = None
            steps = 0
            reached = bool(np.all(np.abs(r_target - self.r_) <= tol))
            if self.cfg.dry_run:
                # nothing moves, so the measured pose cannot converge: send (and log) the
                # planned increments once, at the speed limits, like a real motion would
                d = r_target - r_start
                n_plan = int(np.ceil(np.max(np.abs(d) / (self.limits.max_speed
                                                         * self.limits.period_s)) - 1e-9))
                for _ in range(min(n_plan, n)):
                    obs = self._step(d / n_plan, "move", saturation="scale")
                    steps += 1
            while not self.cfg.dry_run and not reached and steps < n:
                u, _ = self.safety.saturate(r_target - self.r_, "scale")
                obs = self._step(u, "move", saturation="scale")
                steps += 1
                reached = bool(np.all(np.abs(r_target - self.r_) <= tol))
            if obs is None:
                obs = self._observe("move", None, {"clamped": False})
            obs.info.update(reached=reached, steps=steps, u_applied=self.r_ - r_start)
            return obs

    def sample_r(self, rng: np.random.Generator) -> np.ndarray:
        """A uniformly random pose inside both boxes with the grippers between
        ``sample_min/max_distance_ratio`` x rod length apart (and within the safety rules)."""
        c: UR5Config = self.cfg
        lo = max(c.sample_min_distance_ratio * self.rod_length_m, c.min_gripper_distance_m)
        hi = min(c.sample_max_distance_ratio * self.rod_length_m,
                 self.limits.max_gripper_distance_m)
        for _ in range(10000):
            r = rng.uniform(self.r_low, self.r_high)
            if lo <= gripper_distance(r) <= hi and self.safety.violation(r) is None:
                return r
        from rodexp.interfaces import InfeasibleCommandError

        raise InfeasibleCommandError("sample_r: no pose found in 10000 draws; check the arms' "
                                     "boxes and the sample distance ratios")

    @property
    def r(self) -> np.ndarray:
        self._require()
        return self.r_.copy()

    @property
    def step_limit(self) -> np.ndarray:
        """(6,) the largest increment per control period the safety layer lets through
        (speed limit x period)."""
        return self.limits.max_speed * self.limits.period_s

    def step_constraints(self, max_step: np.ndarray) -> Any:
        """The safety rules at the measured pose as limits of the next increment (the
        constrained controller keeps them; ``SafetyLayer.step_constraints``)."""
        self._require()
        return self.safety.step_constraints(self.r_, max_step)

    def report_lost(self, reason: str = "reported by the caller") -> None:
        """The rod is lost (e.g. the centerline extractor failed): stop both arms now; until
        ``clear_lost()`` or ``reset()`` only zero commands are accepted (others raise
        RodLostError)."""
        self.safety.report_lost(reason)

    def clear_lost(self) -> None:
        self.safety.clear_lost()

    def state(self) -> dict[str, Any]:
        return {"r": None if self.r_ is None else self.r_.tolist(), "step": self.step_,
                "cell": self.cfg.cell, "dry_run": self.cfg.dry_run,
                "n_safety_trips": self.safety.n_trips_, "last_trip": self.safety.last_trip_}

    # ------------------------------------------------------------------ closing
    def _close_hardware(self) -> None:
        arms, self.arms_ = self.arms_, None
        if arms is not None:
            for arm in arms:
                with contextlib.suppress(Exception):
                    arm.speedStop(self.cfg.stop_deceleration_mps2)
            for arm in arms:
                with contextlib.suppress(Exception):
                    arm.stopScript()
            for arm in arms:
                with contextlib.suppress(Exception):
                    arm.close()
        cam, self.camera_ = self.camera_, None
        if cam is not None:
            with contextlib.suppress(Exception):
                cam.close()

    def close(self) -> None:
        """speedStop both arms, stopScript, disconnect, release the camera, close the
        recording. Idempotent."""
        self._close_hardware()
        if self.recorder_ is not None:
            self.recorder_.close()
            self.recorder_ = None
        if self._atexit is not None:
            atexit.unregister(self._atexit)
            self._atexit = None
