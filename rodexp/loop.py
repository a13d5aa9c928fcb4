"""The one closed servo loop; every task that servos calls :func:`servo`.

Per control period k (NOTES.md, "The loop")::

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
    InfeasibleCommandError,
    Observation,
    ObservationError,
    SolverError,
)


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

    def validate(self) -> None:
        allowed = ("hold", "skip", "abort")
        if self.on_bad_observation not in allowed:
            raise ValueError(f"on_bad_observation {self.on_bad_observation!r} not in {allowed}")
        if self.saturation not in ("scale", "clip"):
            raise ValueError(f"saturation {self.saturation!r} not in ('scale', 'clip')")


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


def saturate(
    u: np.ndarray,
    is_angular: np.ndarray,
    max_linear: float,
    max_angular: float,
    mode: str = "scale",
) -> tuple[np.ndarray, bool]:
    """Limit a command per DOF: |u_i| <= max_linear (m) or max_angular (rad) per step.

    Returns (u_saturated, was_saturated). Non-finite commands raise ValueError: a NaN must
    never reach a robot.
    """
    import math

    u = np.asarray(u, dtype=float)
    if (
        u.ndim == 1
        and u.size <= 8
        and type(max_linear) in (float, int)
        and type(max_angular) in (float, int)
        and max_linear > 0
        and max_angular > 0
    ):
        # a few DOFs: plain Python floats cost a fraction of the NumPy calls below
        ul = u.tolist()
        angular = np.asarray(is_angular, dtype=bool).reshape(-1).tolist()
        if len(angular) == len(ul):
            if not all(map(math.isfinite, ul)):
                raise ValueError(f"controller produced a non-finite command {u!r}")
            lims = [max_angular if a else max_linear for a in angular]
            worst = max(map(lambda x, lim: abs(x) / lim, ul, lims), default=0.0)
            if worst <= 1.0:
                return u, False
            if mode == "scale":
                return u / worst, True
            if mode == "clip":
                return np.array(list(map(lambda x, lim: min(max(x, -lim), lim), ul, lims))), True
            raise ValueError(f"saturation mode {mode!r} not in ('scale', 'clip')")
    if not np.all(np.isfinite(u)):
        raise ValueError(f"controller produced a non-finite command {u!r}")
    limits = np.where(np.asarray(is_angular, dtype=bool), max_angular, max_linear)
    ratio = np.abs(u) / limits
    worst = float(ratio.max()) if ratio.size else 0.0
    if worst <= 1.0:
        return u, False
    if mode == "scale":
        return u / worst, True
    if mode == "clip":
        return np.clip(u, -limits, limits), True
    raise ValueError(f"saturation mode {mode!r} not in ('scale', 'clip')")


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
        if ref is not None:
            try:
                raw = extractor.extract(obs.image, reference_px=ref)
            except TypeError:  # an extractor without the optional argument
                raw = extractor.extract(obs.image)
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


def random_target_motion(
    backend: Any, obs: Observation, rng: np.random.Generator, limits: np.ndarray
) -> Iterator[Observation]:
    """Endless random motion from ``obs``: a random feasible target (``backend.sample_r``),
    reached in equal increments no larger than ``limits`` (q,) per DOF, then the next one.
    Yields the observation after every increment (for datasets and feature fitting)."""
    r = np.asarray(obs.r, dtype=float)
    while True:
        delta = np.asarray(backend.sample_r(rng), dtype=float) - r
        n_sub = max(1, int(np.ceil(np.max(np.abs(delta) / limits))))
        for _ in range(n_sub):
            obs = backend.apply(delta / n_sub)
            yield obs
        r = np.asarray(obs.r, dtype=float)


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
    is_ang = np.asarray(getattr(backend, "dof_is_angular", np.zeros(q, bool)), dtype=bool)
    amp = np.where(is_ang, init.amplitude_rad, init.amplitude_m)
    rng = np.random.default_rng(init.seed)
    if init.method == "identity":
        return np.eye(p, q), obs
    if init.method == "random":
        return rng.normal(scale=1.0 / np.sqrt(q), size=(p, q)), obs
    n_moves = init.n_moves if init.n_moves > 0 else 2 * q
    moves = []
    for i in range(min(n_moves, 2 * q)):
        d = np.zeros(q)
        d[i // 2] = 1.0 if i % 2 == 0 else -1.0
        moves.append(d)
    while len(moves) < n_moves:
        d = rng.normal(size=q)
        moves.append(d / np.abs(d).max())
    c_prev = centerline_of(obs, extractor)
    s_prev = encode(features, c_prev)
    U, Y = [], []
    total = np.zeros(q)
    for d in moves:
        u = d * amp
        obs = backend.apply(u)
        c_prev = centerline_of(obs, extractor, previous=c_prev)
        s = encode(features, c_prev)
        U.append(u)
        Y.append(s - s_prev)
        s_prev = s
        total += u
    from rodexp.plugins.estimators.init import jacobian_from_moves

    J0 = jacobian_from_moves(np.array(U), np.array(Y))  # least squares; rank-checked
    if init.return_to_start and np.any(total != 0):
        obs = backend.apply(-total)
    return J0, obs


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
) -> ServoResult:
    """Drive the rod from the shape in ``obs`` to ``c_star``; returns the run's result.

    ``on_step(k, metrics)`` is called after every step with T1, T2, T3, |u|, |e| (for
    logging as it happens). Stops when converged (RMS point error <= cfg.tol) or after
    cfg.max_steps. A command the backend refuses (``InfeasibleCommandError``: rod
    overstretched, outside the workspace, with the backend's ``on_infeasible=raise``) or a
    failed rod solve ends the servo for this target as not converged, with ``reason`` and
    ``message`` saying why; with ``on_infeasible=clamp`` the backend clips instead and the
    clipped steps are counted in ``n_clamped``.
    """
    c_star = np.asarray(c_star, dtype=float)
    s_star = encode(features, c_star)
    is_ang = np.asarray(getattr(backend, "dof_is_angular", np.zeros(backend.q, bool)), bool)
    bind = getattr(estimator, "bind", None)
    if callable(bind):  # estimators that need the backend (the finite-difference oracle)
        bind(backend, features)
    estimator.reset(np.array(J0, dtype=float))
    c = centerline_of(obs, extractor)
    s = encode(features, c)
    s_hat = s.copy()
    history: dict[str, list[float]] = {
        k: [] for k in (
            "T1", "T2", "T3", "u_norm", "e_norm", "saturated", "step_ms", "extract_ms"
        )
    }
    centerlines = [c]
    t0 = time.perf_counter()
    T3 = metrics.t3(c, c_star)
    if metrics.converged(c, c_star, cfg.tol):
        return ServoResult(True, 0, T3, metrics.rms_point_error(c, c_star), 0.0, history,
                           centerlines, estimator.J, "converged")
    reason, message = "max_steps", ""
    done = False
    k = 0
    n_clamped = n_saturated = n_bad = n_resets = 0
    bad_in_row = diverging_in_row = 0
    holding = False
    u_since = np.zeros(backend.q)  # motion since the last good frame
    J0 = np.array(J0, dtype=float)
    for k in range(1, cfg.max_steps + 1):
        t_step = time.perf_counter()
        if holding:
            u, sat = np.zeros(backend.q), False
        else:
            u_raw = np.asarray(controller.command(s, s_star, estimator.J), dtype=float)
            u, sat = saturate(
                u_raw.reshape(-1), is_ang, cfg.max_linear_step_m, cfg.max_angular_step_rad,
                cfg.saturation,
            )
        step_ms = (time.perf_counter() - t_step) * 1e3
        try:
            obs = backend.apply(u)
        except InfeasibleCommandError as exc:
            # the backend refused (on_infeasible=raise): this target ends, not converged
            reason, message = "infeasible", str(exc)
            break
        except SolverError as exc:
            reason, message = "solver_error", str(exc)
            break
        n_clamped += int(bool(obs.info.get("clamped", False)))
        n_saturated += int(sat)
        u_since = u_since + np.asarray(obs.info.get("u_applied", u), dtype=float)
        t_extract = time.perf_counter()
        try:
            c = centerline_of(obs, extractor, previous=c)
            t_step = time.perf_counter()
            extract_ms = (t_step - t_extract) * 1e3
            s_new = encode(features, c)
        except ObservationError as exc:
            n_bad += 1
            bad_in_row += 1
            if cfg.on_bad_observation == "abort" or bad_in_row > cfg.max_bad_frames:
                reason, message = "bad_observation", f"{bad_in_row} bad frame(s): {exc}"
                break
            holding = cfg.on_bad_observation == "hold"
            continue
        bad_in_row, holding = 0, False
        u_applied, u_since = u_since, np.zeros(backend.q)
        y = s_new - s
        J_prior = np.array(estimator.J, copy=True)
        J_new = np.asarray(estimator.update(u_applied, y))
        step_ms += (time.perf_counter() - t_step) * 1e3
        T2 = metrics.t2(y, J_prior, u_applied)
        # an estimate that is not finite or has grown by 1e6 over J_0 is reset at once
        blown_up = not np.all(np.isfinite(J_new)) or (
            np.linalg.norm(J_new) > 1e6 * max(np.linalg.norm(J0), 1e-300)
        )
        if blown_up or T2 > cfg.divergence_ratio * np.linalg.norm(y) + 1e-12:
            diverging_in_row += 1
        else:
            diverging_in_row = 0
        if diverging_in_row >= cfg.divergence_patience or blown_up:
            n_resets += 1
            diverging_in_row = 0
            if n_resets > cfg.max_estimator_resets:
                reason, message = "diverged", f"estimator reset {n_resets - 1} times"
                break
            estimator.reset(J0)
        s_hat = s_hat + J_prior @ u_applied  # a-priori J: see metrics.t1
        s = s_new
        T3 = metrics.t3(c, c_star)
        row = {
            "T1": metrics.t1(s, s_hat),
            "T2": T2,
            "T3": T3,
            "u_norm": float(np.linalg.norm(u_applied)),
            "e_norm": float(np.linalg.norm(s_star - s)),
            "saturated": float(sat),
            "step_ms": step_ms,
            "extract_ms": extract_ms,
        }
        for key, value in row.items():
            history[key].append(value)
        centerlines.append(c)
        if on_step is not None:
            on_step(k, row)
        if metrics.converged(c, c_star, cfg.tol):
            reason, done = "converged", True
            break
    return ServoResult(
        converged=done,
        steps=k,
        final_T3=T3,
        final_rms=metrics.rms_point_error(c, c_star),
        time_s=time.perf_counter() - t0,
        history=history,
        centerlines=centerlines,
        J=np.array(estimator.J),
        reason=reason,
        n_clamped=n_clamped,
        n_saturated=n_saturated,
        message=message,
        n_bad_frames=n_bad,
        n_estimator_resets=n_resets,
    )
