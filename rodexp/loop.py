"""The one closed servo loop; every task that servos calls :func:`servo`.

Per control period k::

    c_k = centerline(observation)           (N, 2)
    s_k = features.encode(c_k)              (p,)
    y_k = s_k - s_{k-1}, u_k = r_k - r_{k-1}
    J_k = estimator.update(u_k, y_k)        (p, q)
    u   = controller.command(s_k, s*, J_k)  (q,)
    u   = saturate(u)                       the one place where limits are applied
    observation = backend.apply(u)

The loop knows no rod physics and no image processing: it talks to plugins only.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rodexp import metrics
from rodexp.interfaces import (
    ConstrainedBackend,
    InfeasibleCommandError,
    Observation,
    ObservationError,
    SamplingBackend,
    SolverError,
    WatchdogBackend,
    angular_mask,
)
from rodexp.jacobian_init import axis_moves, jacobian_from_moves
from rodexp.limits import saturate_to
from rodexp.qp import project


@dataclass
class JacobianInit:
    """How J_0 is obtained (Sec. 4.2: small non-collinear exploratory motions, not I).

    method: ``explore`` (moves, then least squares), ``identity`` or ``random``.
    n_moves: number of exploratory moves (>= q for a full-rank J_0; default 2 q when 0).
    amplitude_m / amplitude_rad: size of each move along linear / angular DOFs.
    return_to_start: move back to the starting pose after exploring.
    """

    method: str = "explore"
    n_moves: int = 0
    amplitude_m: float = 0.005
    amplitude_rad: float = 0.03
    return_to_start: bool = True
    seed: int = 0

    def validate(self) -> None:
        allowed = ("explore", "identity", "random")
        if self.method not in allowed:
            raise ValueError(f"jacobian_init.method {self.method!r} not in {allowed}")


@dataclass
class ServoConfig:
    """Loop settings. SI units in the names; limits apply per step, per DOF.

    tol: convergence threshold on the RMS point error between c and c* (centerline units);
      ``deform`` sets it from ``tol_rel`` x rod length in the direct path.
    saturation: ``scale`` shrinks the whole command so every DOF is within its limit
      (keeps the direction); ``clip`` clips each DOF independently.
    on_bad_observation: what to do with a frame whose centerline or features cannot be
      used (empty mask, lost rod, NaN): ``hold`` (default, safe: command no motion and wait
      for a good frame), ``skip`` (keep servoing from the last good features), ``abort``
      (end this target). After ``max_bad_frames`` bad frames in a row the target is aborted.
      The motion made since the last good frame is accumulated, so the next estimator
      update uses the pair (sum of u, s_new - s_last_good).
    explore_after_plan: with a planner, estimate J_0 again by exploratory moves where the
      planned path ends (J_0 from the start pose describes the start, not the arrival).
    refine: ``centerline``: when the local servo stalls above tolerance (the median of
      max_i |u_i| / max_step_i over the last ``refine_window`` steps below ``refine_u_rel``,
      no limit active), go on servoing on the centerline itself (the 2N coordinates as
      features, J_0 by exploratory moves there): the shape features can have no gradient
      left where the shape still differs (their resolution), the centerline always has.
      ``none``: the paper's servo on the features only.
    revert_bad_plan / plan_accept_ratio: when the planned path ends with T3 above
      ``plan_accept_ratio`` x its value at the start (a plan worth its steps cuts the error
      by far more), go back to the start and servo locally from there.
    divergence_ratio / divergence_patience: the estimator is declared diverging when its
      a-priori prediction error exceeds ``divergence_ratio`` x ||y|| (plus 1e-12) for
      ``divergence_patience`` steps in a row, or J is not finite; it is then reset to J_0
      (``n_estimator_resets``); after ``max_estimator_resets`` the target is aborted.
    """

    max_steps: int = 300
    tol: float = 0.004
    max_linear_step_m: float = 0.01
    max_angular_step_rad: float = 0.1
    saturation: str = "scale"
    jacobian_init: JacobianInit = field(default_factory=JacobianInit)
    on_bad_observation: str = "hold"
    max_bad_frames: int = 10
    divergence_ratio: float = 20.0
    divergence_patience: int = 3
    max_estimator_resets: int = 5
    explore_after_plan: bool = True
    revert_bad_plan: bool = True
    plan_accept_ratio: float = 0.5
    refine: str = "none"
    refine_window: int = 10
    refine_u_rel: float = 0.05

    def validate(self) -> None:
        allowed = ("hold", "skip", "abort")
        if self.on_bad_observation not in allowed:
            raise ValueError(f"on_bad_observation {self.on_bad_observation!r} not in {allowed}")
        if self.saturation not in ("scale", "clip"):
            raise ValueError(f"saturation {self.saturation!r} not in ('scale', 'clip')")
        if self.refine not in ("none", "centerline"):
            raise ValueError(f"refine {self.refine!r} not in ('none', 'centerline')")


@dataclass
class ServoResult:
    converged: bool
    steps: int
    final_T3: float
    final_rms: float
    time_s: float
    history: dict[str, list[float]]
    centerlines: list[np.ndarray]
    J: np.ndarray
    reason: str
    n_clamped: int = 0
    n_saturated: int = 0
    message: str = ""
    n_bad_frames: int = 0
    n_estimator_resets: int = 0
    n_limit_steps: int = 0  # steps where a workspace, angle or stretch limit bound the command
    steps_plan: int = 0  # steps spent following the planner's waypoints (part of ``steps``)
    steps_explore: int = 0  # exploratory steps for J_0 after the plan (part of ``steps``)
    r_final: np.ndarray | None = None  # the pose at the end
    plan_reverted: bool = False  # the plan led no closer to c*: back to the start, servoed
    refined: bool = False  # the servo went on on the centerline (refine=centerline)


def saturate(
    u: np.ndarray,
    is_angular: np.ndarray,
    max_linear: float,
    max_angular: float,
    mode: str = "scale",
) -> tuple[np.ndarray, bool]:
    """Limit a command per DOF: |u_i| <= max_linear (m) or max_angular (rad) per step.

    Returns (u_saturated, was_saturated). Non-finite commands raise ValueError: a NaN must
    never reach a robot. :func:`saturate_to` with the per-DOF limits.
    """
    if type(max_linear) in (float, int) and type(max_angular) in (float, int):
        # a few DOFs: a list of plain floats costs a fraction of the NumPy calls
        angular = np.asarray(is_angular, dtype=bool).reshape(-1).tolist()
        limits: Any = [max_angular if a else max_linear for a in angular]
    else:
        limits = np.where(np.asarray(is_angular, dtype=bool), max_angular, max_linear)
    return saturate_to(u, limits, mode)


def centerline_of(
    obs: Observation, extractor: Any = None, previous: np.ndarray | None = None
) -> np.ndarray:
    """The observation's centerline: from the backend directly, or extracted from its image.

    With an image, the extractor orders the points from the end nearest
    ``obs.info["reference_px"]`` when the backend provides it (where gripper 0's marker
    is); and when ``previous`` (the last centerline) is given, a result that matches the
    previous one better reversed is reversed: the two ends cannot swap between frames.
    An extractor with ``observe(image, info, previous)`` (every built-in one) does this
    itself and also checks that the centerline is plausible (length, coverage, continuity,
    jump, ends at the markers): an implausible frame raises ObservationError, a bad frame.
    """
    observe = getattr(extractor, "observe", None)
    if callable(observe) and obs.image is not None:
        c = np.asarray(observe(obs.image, obs.info or {}, previous), dtype=float)
    elif extractor is not None and obs.image is not None:
        ref = obs.info.get("reference_px") if obs.info else None
        if ref is not None and takes_reference_px(extractor):
            raw = extractor.extract(obs.image, reference_px=ref)
        else:
            raw = extractor.extract(obs.image)
        c = np.asarray(raw, dtype=float)
        if previous is not None and np.shape(previous) == c.shape:
            if np.linalg.norm(c[::-1] - previous) < np.linalg.norm(c - previous):
                c = c[::-1].copy()
    elif obs.centerline is not None:
        c = np.asarray(obs.centerline, dtype=float)
    else:
        raise ObservationError(
            "observation has neither a centerline nor an image with a centerline extractor"
        )
    if c.ndim != 2 or c.shape[1] != 2 or len(c) < 2:
        raise ObservationError(f"centerline must have shape (N, 2), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ObservationError("centerline contains NaN or inf")
    return c


def takes_reference_px(extractor: Any) -> bool:
    """Whether ``extractor.extract`` accepts the optional keyword ``reference_px`` (the
    pixel to start the ordering from), decided from its signature: a parameter of that name,
    or ``**kwargs``. (Not by calling and catching TypeError, which would also swallow a
    TypeError raised inside the extractor.)"""
    import inspect

    try:
        params = inspect.signature(extractor.extract).parameters.values()
    except (TypeError, ValueError):  # no signature to read (a builtin): pass only the image
        return False
    return any(
        (p.name == "reference_px" and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY))
        or p.kind == p.VAR_KEYWORD
        for p in params
    )


def random_target_motion(
    backend: Any, obs: Observation, rng: np.random.Generator, limits: np.ndarray
) -> Iterator[Observation]:
    """Endless random motion from ``obs``: a random feasible target (``backend.sample_r``),
    reached in equal increments no larger than ``limits`` (q,) per DOF, then the next one.
    Yields the observation after every increment (for datasets and feature fitting).

    The one random-target motion of the code base: feature fitting, the ``generate`` task's
    single walk (mode ``targets``) and the UR5's dataset collection all move this way."""
    if not isinstance(backend, SamplingBackend):
        raise TypeError(
            f"random motion needs a backend that samples feasible poses (sample_r), got "
            f"{type(backend).__name__}")
    r = np.asarray(obs.r, dtype=float)
    while True:
        delta = np.asarray(backend.sample_r(rng), dtype=float) - r
        n_sub = max(1, int(np.ceil(np.max(np.abs(delta) / limits))))
        for _ in range(n_sub):
            obs = backend.apply(delta / n_sub)
            yield obs
        r = np.asarray(obs.r, dtype=float)


class CenterlineFeatures:
    """The centerline itself as features: s = c flattened (2N,). What ``refine=centerline``
    servoes on once the shape features stall."""

    def encode(self, C: np.ndarray) -> np.ndarray:
        """(M, 2N) or (M, N, 2) -> (M, 2N)."""
        C = np.asarray(C, dtype=float)
        return C.reshape(C.shape[0], -1)


def encode(features: Any, c: np.ndarray) -> np.ndarray:
    s = np.asarray(features.encode(c.reshape(1, -1)), dtype=float).reshape(-1)
    if not np.all(np.isfinite(s)):
        raise ObservationError("feature vector contains NaN or inf")
    return s


def initial_jacobian(
    backend: Any,
    features: Any,
    init: JacobianInit,
    p: int,
    obs: Observation,
    extractor: Any = None,
) -> tuple[np.ndarray, Observation]:
    """J_0 by small non-collinear exploratory moves (Sec. 4.2), or identity / random.

    ``explore``: moves +a e_i then -a e_i for each DOF i in turn (2q moves, the default),
    or for n_moves > 2q additional random unit moves; J_0 = Y U^+ (least squares).
    Returns (J_0, the observation after exploring).
    """
    q = backend.q
    amp = np.where(angular_mask(backend), init.amplitude_rad, init.amplitude_m)
    rng = np.random.default_rng(init.seed)
    if init.method == "identity":
        return np.eye(p, q), obs
    if init.method == "random":
        return rng.normal(scale=1.0 / np.sqrt(q), size=(p, q)), obs
    n_moves = init.n_moves if init.n_moves > 0 else 2 * q
    moves = axis_moves(amp)[:n_moves]
    while len(moves) < n_moves:
        d = rng.normal(size=q)
        moves.append(d / np.abs(d).max() * amp)
    c_prev = centerline_of(obs, extractor)
    s_prev = encode(features, c_prev)
    U, Y = [], []
    total = np.zeros(q)
    for u in moves:
        obs = backend.apply(u)
        c_prev = centerline_of(obs, extractor, previous=c_prev)
        s = encode(features, c_prev)
        U.append(u)
        Y.append(s - s_prev)
        s_prev = s
        total += u
    J0 = jacobian_from_moves(np.array(U), np.array(Y))  # least squares; rank-checked
    if init.return_to_start and np.any(total != 0):
        obs = backend.apply(-total)
    return J0, obs


class _Run:
    """The state of one servo run: the last good frame, the counters and the history.

    ``step(u, phase)`` carries out one control period (apply, observe, update the estimator,
    metrics) and returns False when the run must end (``reason`` says why).
    """

    def __init__(self, backend, features, estimator, c_star, cfg, obs, J0, extractor, on_step):
        self.backend, self.features, self.estimator = backend, features, estimator
        self.cfg, self.extractor, self.on_step = cfg, extractor, on_step
        self.c_star = c_star
        self.s_star = encode(features, c_star)
        q = backend.q
        self.is_ang = angular_mask(backend)
        self.max_step = np.where(self.is_ang, cfg.max_angular_step_rad, cfg.max_linear_step_m)
        self.constrained = isinstance(backend, ConstrainedBackend)
        # J0 None: a planner run that estimates J_0 where its path ends (see servo)
        self.J0 = np.zeros((self.s_star.size, q)) if J0 is None else np.array(J0, dtype=float)
        self.j_ready = J0 is not None  # the estimator holds an estimate
        if self.j_ready:
            estimator.reset(self.J0.copy())
        self.c = centerline_of(obs, extractor)
        self.s = encode(features, self.c)
        self.r = np.asarray(obs.r, dtype=float).copy()
        self.r_good = self.r.copy()  # the pose of the last good frame
        self.s_hat = self.s.copy()
        self.history: dict[str, list[float]] = {
            k: [] for k in (
                "T1", "T2", "T3", "u_norm", "e_norm", "saturated", "step_ms", "extract_ms",
                "u_rel", "limit", "phase",
            )
        }
        self.centerlines = [self.c]
        self.T3 = metrics.t3(self.c, c_star)
        self.k = 0
        self.reason, self.message, self.done = "max_steps", "", False
        self.n_clamped = self.n_saturated = self.n_bad = self.n_resets = self.n_limit = 0
        self.bad_in_row = self.diverging_in_row = 0
        self.holding = False
        self.u_since = np.zeros(q)  # motion since the last good frame
        self.steps_in: dict[str, int] = {}
        self.plan_reverted = False
        self.refined = False

    def constraints(self):
        return self.backend.step_constraints(self.max_step) if self.constrained else None

    def step(self, u: np.ndarray, sat: bool, step_ms: float, phase: int,
             binding: bool = False) -> bool:
        """One control period with the (already limited) command ``u``."""
        cfg, backend = self.cfg, self.backend
        self.k += 1
        try:
            obs = backend.apply(u)
        except InfeasibleCommandError as exc:
            # the backend refused (on_infeasible=raise): this target ends, not converged
            self.reason, self.message = "infeasible", str(exc)
            return False
        except SolverError as exc:
            self.reason, self.message = "solver_error", str(exc)
            return False
        clamped = bool(obs.info.get("clamped", False))
        self.n_clamped += int(clamped)
        self.n_saturated += int(sat)
        u_applied_now = np.asarray(obs.info.get("u_applied", u), dtype=float)
        self.r = np.asarray(obs.r, dtype=float).copy()
        self.u_since = self.u_since + u_applied_now
        t_extract = time.perf_counter()
        try:
            c = centerline_of(obs, self.extractor, previous=self.c)
            t_step = time.perf_counter()
            extract_ms = (t_step - t_extract) * 1e3
            s_new = encode(self.features, c)
        except ObservationError as exc:
            self.n_bad += 1
            self.bad_in_row += 1
            if cfg.on_bad_observation == "abort" or self.bad_in_row > cfg.max_bad_frames:
                self.reason = "bad_observation"
                self.message = f"{self.bad_in_row} bad frame(s): {exc}"
                if isinstance(backend, WatchdogBackend):  # stop, latch until reset
                    backend.report_lost(self.message)
                return False
            self.holding = cfg.on_bad_observation == "hold"
            return True
        self.c = c
        self.r_good = self.r.copy()
        self.bad_in_row, self.holding = 0, False
        u_applied, self.u_since = self.u_since, np.zeros(backend.q)
        y = s_new - self.s
        T1 = T2 = float("nan")
        if phase == PHASE_SERVO:  # following a plan or exploring needs no estimate
            estimator = self.estimator
            J_prior = np.array(estimator.J, copy=True)
            J_new = np.asarray(estimator.update(u_applied, y))
            step_ms += (time.perf_counter() - t_step) * 1e3
            T2 = metrics.t2(y, J_prior, u_applied)
            # an estimate that is not finite or has grown by 1e6 over J_0 is reset at once
            blown_up = not np.all(np.isfinite(J_new)) or (
                np.linalg.norm(J_new) > 1e6 * max(np.linalg.norm(self.J0), 1e-300)
            )
            if blown_up or T2 > cfg.divergence_ratio * np.linalg.norm(y) + 1e-12:
                self.diverging_in_row += 1
            else:
                self.diverging_in_row = 0
            if self.diverging_in_row >= cfg.divergence_patience or blown_up:
                self.n_resets += 1
                self.diverging_in_row = 0
                if self.n_resets > cfg.max_estimator_resets:
                    self.reason = "diverged"
                    self.message = f"estimator reset {self.n_resets - 1} times"
                    return False
                estimator.reset(self.J0)
            self.s_hat = self.s_hat + J_prior @ u_applied  # a-priori J: see metrics.t1
            T1 = metrics.t1(s_new, self.s_hat)
        else:
            self.s_hat = s_new.copy()  # T1 integrates from where the local servo starts
        self.s = s_new
        self.T3 = metrics.t3(c, self.c_star)
        limit = clamped or binding
        self.n_limit += int(limit)
        row = {
            "T1": T1,
            "T2": T2,
            "T3": self.T3,
            "u_norm": float(np.linalg.norm(u_applied)),
            "e_norm": float(np.linalg.norm(self.s_star - self.s)),
            "saturated": float(sat),
            "step_ms": step_ms,
            "extract_ms": extract_ms,
            "u_rel": float(np.max(np.abs(u_applied) / self.max_step)) if u.size else 0.0,
            "limit": float(limit),
            "phase": float(phase),
        }
        for key, value in row.items():
            self.history[key].append(value)
        self.centerlines.append(c)
        if self.on_step is not None:
            self.on_step(self.k, row)
        if metrics.converged(c, self.c_star, cfg.tol):
            self.reason, self.done = "converged", True
            return False
        return True

    def limited(self, u_raw: np.ndarray, cons: Any) -> tuple[np.ndarray, bool, bool]:
        """The command the robot receives: ``u_raw`` within the step limits (saturation),
        and whether a workspace, angle or stretch limit binds it (diagnosis)."""
        cfg = self.cfg
        u, sat = saturate(u_raw.reshape(-1), self.is_ang, cfg.max_linear_step_m,
                          cfg.max_angular_step_rad, cfg.saturation)
        binding = bool(cons.binding(u_raw.reshape(-1))) if cons is not None else False
        return u, sat, binding

    def result(self, t0: float) -> ServoResult:
        return ServoResult(
            converged=self.done,
            steps=self.k,
            final_T3=self.T3,
            final_rms=metrics.rms_point_error(self.c, self.c_star),
            time_s=time.perf_counter() - t0,
            history=self.history,
            centerlines=self.centerlines,
            J=np.array(self.estimator.J if self.j_ready else self.J0),
            reason=self.reason,
            n_clamped=self.n_clamped,
            n_saturated=self.n_saturated,
            message=self.message,
            n_bad_frames=self.n_bad,
            n_estimator_resets=self.n_resets,
            n_limit_steps=self.n_limit,
            steps_plan=self.steps_in.get("plan", 0),
            steps_explore=self.steps_in.get("explore", 0),
            r_final=self.r.copy(),
            plan_reverted=self.plan_reverted,
            refined=self.refined,
        )


PHASE_SERVO, PHASE_PLAN, PHASE_EXPLORE = 0, 1, 2


def _follow(run: _Run, waypoints: np.ndarray, max_steps: int, reach_tol: float = 1e-3,
            patience: int = 3) -> bool:
    """Move through ``waypoints`` (K, q) in straight lines at the step limits (the direction
    kept), projected onto the backend's limits when it states them. A waypoint counts as
    reached within ``reach_tol`` steps of it, or when the motion towards it stops making
    progress for ``patience`` steps (a limit in the way): the local servo takes over from
    there. Returns False when the run must end (converged, failed, out of steps)."""
    start = run.k
    for wp in np.asarray(waypoints, dtype=float).reshape(-1, run.backend.q):
        best, stuck = np.inf, 0
        while run.k - start < max_steps and run.k < run.cfg.max_steps:
            d = wp - run.r
            dist = float(np.max(np.abs(d) / run.max_step))
            if dist <= reach_tol:
                break
            if dist < best - 1e-3:
                best, stuck = dist, 0
            else:
                stuck += 1
                if stuck >= patience:
                    break
            t_step = time.perf_counter()
            cons = run.constraints()
            if run.holding:
                u, sat, binding = np.zeros(run.backend.q), False, False
            else:
                u_des = d / max(dist, 1.0)  # at most one maximal step along the line
                if cons is not None and cons.violation(u_des) > 0:
                    u_des = project(u_des, cons)
                u, sat, binding = run.limited(u_des, cons)
            if not run.step(u, sat, (time.perf_counter() - t_step) * 1e3, PHASE_PLAN, binding):
                return False
        if run.k >= run.cfg.max_steps:
            return False
    return True


def _explore(run: _Run, init: JacobianInit) -> bool:
    """J_0 at the current pose by exploratory +a/-a moves along each DOF (the same moves as
    :func:`initial_jacobian`), each one a counted step of the run; the estimator restarts
    from it. Returns False when the run must end."""
    amp = np.where(run.is_ang, init.amplitude_rad, init.amplitude_m)
    U, Y = [], []
    for u in axis_moves(amp):
        cons = run.constraints()
        if cons is not None and cons.violation(u) > 0:
            u = -u  # explore away from a limit
        s_before, r_before = run.s.copy(), run.r_good.copy()
        if not run.step(u, False, 0.0, PHASE_EXPLORE):
            return False
        if run.bad_in_row == 0:  # a pair from the last good frame to this one
            U.append(run.r - r_before)
            Y.append(run.s - s_before)
    try:
        run.J0 = jacobian_from_moves(np.array(U), np.array(Y))
    except ValueError:
        pass  # too few good moves (bad frames): keep the J_0 the run has
    run.estimator.reset(run.J0.copy())
    run.j_ready = True
    return True


def servo(
    backend: Any,
    features: Any,
    estimator: Any,
    controller: Any,
    c_star: np.ndarray,
    cfg: ServoConfig,
    obs: Observation,
    J0: np.ndarray,
    extractor: Any = None,
    on_step: Callable[[int, dict[str, float]], None] | None = None,
    planner: Any = None,
) -> ServoResult:
    """Drive the rod from the shape in ``obs`` to ``c_star``; returns the run's result.

    ``on_step(k, metrics)`` is called after every step with T1, T2, T3, |u|, |e| (for
    logging as it happens). Stops when converged (RMS point error <= cfg.tol) or after
    cfg.max_steps. A command the backend refuses (``InfeasibleCommandError``: rod
    overstretched, outside the workspace, with the backend's ``on_infeasible=raise``) or a
    failed rod solve ends the servo for this target as not converged, with ``reason`` and
    ``message`` saying why; with ``on_infeasible=clamp`` the backend clips instead and the
    clipped steps are counted in ``n_clamped``.

    With a ``planner`` (the global layer): first the planner's waypoints are followed
    (``steps_plan``; the estimator is not updated meanwhile), then J_0 is estimated at the
    arrival by exploratory moves (``steps_explore``) when ``J0`` is None or
    ``cfg.explore_after_plan`` is set, then the local servo finishes. Every one of these
    steps counts against ``cfg.max_steps``. Without a planner the run is the paper's local
    servo from ``obs`` with ``J0`` (whose exploratory moves the caller made beforehand).
    """
    c_star = np.asarray(c_star, dtype=float)
    bind = getattr(estimator, "bind", None)
    if callable(bind):  # estimators that need the backend (the finite-difference oracle)
        bind(backend, features)
    run = _Run(backend, features, estimator, c_star, cfg, obs, J0, extractor, on_step)
    t0 = time.perf_counter()
    if metrics.converged(run.c, c_star, cfg.tol):
        run.reason, run.done = "converged", True
        return run.result(t0)
    going = True
    if planner is not None:
        waypoints = np.asarray(planner.plan(run.s_star, c_star, run.r, run.s, run.c), float)
        if waypoints.size:
            k0, T3_0, r_0 = run.k, run.T3, run.r.copy()
            going = _follow(run, waypoints, cfg.max_steps)
            if going and cfg.revert_bad_plan and run.T3 > cfg.plan_accept_ratio * T3_0:
                # the plan led no closer to the target shape than where it started (a poor
                # estimate): back to the start, and the local servo from there
                run.plan_reverted = True
                going = _follow(run, r_0[None, :], cfg.max_steps)
            run.steps_in["plan"] = run.k - k0
        if going and (J0 is None or (waypoints.size and cfg.explore_after_plan)):
            if cfg.jacobian_init.method == "explore":
                k0 = run.k
                going = _explore(run, cfg.jacobian_init)
                run.steps_in["explore"] = run.k - k0
            else:  # identity or random: no moves
                run.J0, _ = initial_jacobian(backend, features, cfg.jacobian_init,
                                             run.s.size, obs, extractor)
                estimator.reset(run.J0.copy())
                run.j_ready = True
    elif J0 is None:
        raise ValueError("servo without a planner needs J0")
    accepts = bool(getattr(controller, "accepts_constraints", False))
    k_servo = run.k
    while going and run.k < cfg.max_steps:
        t_step = time.perf_counter()
        cons = run.constraints()
        if run.holding:
            u, sat, binding = np.zeros(backend.q), False, False
        else:
            if accepts:
                u_raw = controller.command(run.s, run.s_star, estimator.J, constraints=cons)
            else:
                u_raw = controller.command(run.s, run.s_star, estimator.J)
            u, sat, binding = run.limited(np.asarray(u_raw, dtype=float), cons)
        going = run.step(u, sat, (time.perf_counter() - t_step) * 1e3, PHASE_SERVO, binding)
        if going and cfg.refine == "centerline" and not run.refined and _stalled(run, k_servo):
            going = _refine(run, cfg)
    return run.result(t0)


def _stalled(run: _Run, since: int) -> bool:
    """The local servo has stopped moving, above tolerance, with no limit active."""
    w = run.cfg.refine_window
    if run.k - since < w:
        return False
    u_rel = run.history["u_rel"][-w:]
    limit = run.history["limit"][-w:]
    return float(np.median(u_rel)) < run.cfg.refine_u_rel and not any(limit)


def _refine(run: _Run, cfg: ServoConfig) -> bool:
    """Go on servoing on the centerline itself (``refine=centerline``): new features, J_0
    by exploratory moves here. Returns False when the run must end."""
    run.refined = True
    run.features = CenterlineFeatures()
    run.s_star = encode(run.features, run.c_star)
    run.s = encode(run.features, run.c)
    bind = getattr(run.estimator, "bind", None)
    if callable(bind):
        bind(run.backend, run.features)
    k0 = run.k
    going = _explore(run, cfg.jacobian_init)
    run.steps_in["explore"] = run.steps_in.get("explore", 0) + run.k - k0
    return going
