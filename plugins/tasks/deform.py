"""Task ``deform``: servo the rod into target shapes (the paper's shape-servoing experiment).

For each target (Sec. 5.3, done the same way in simulation): from the start pose, move the
grippers to a random reachable pose, record its centerline c* (a shape that differs from the
start by at least ``target_min_change_rel`` x rod length RMS per point), go back to the
start (the backend's reset: the simulators restore their start state, the real cell moves
back under its safety rules), estimate J_0 by small exploratory moves, then servo with the
configured features, estimator and controller until the RMS point error is at most
``tol_rel`` x rod length, or ``max_steps`` have passed.

The targets depend only on ``target_seed`` and the backend config, so every job of a sweep
over estimators or controllers works on identical targets.

The feature extractor is fitted on centerlines from random gripper motions (``fit.samples``
shapes) and cached under ``outputs/cache/features/<hash>``, keyed by the backend config,
the features config and the sampling settings, so a second run neither regenerates nor
refits.

Logged: per step ``T1``, ``T2`` (a-priori J), ``T3``, ``u_norm``, ``e_norm`` (for the first
target, with step numbers); per target ``target_steps``, ``target_final_T3``,
``target_converged`` (step = target index); summary ``steps`` (median over targets),
``converged`` (1 if every target converged), ``success_rate``, ``final_T3`` (median),
``final_rms_m`` (``final_rms_px`` with a camera), ``time_s``, ``control_step_ms``, and
``tol_m`` (``tol_px``): the RMS tolerance the loop used (``task.servo.tol`` is derived). Plots:
T3 and |u| over the steps, and the shape progress.

With ``backend.observation=image`` the whole vision pipeline runs in the loop: every frame
goes through the ``centerline`` extractor, the features are fitted on extracted (pixel)
centerlines, T3 is in pixels and convergence is ``tol_px`` RMS per point.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rodexp import diagnosis, loop, metrics
from rodexp.interfaces import PeriodLimitedBackend, Plugin, RecordingBackend, angular_mask
from rodexp.plugins.tasks import paper
from rodexp.plugins.tasks.common import (
    FitSettings,
    fitted_features,
    observation_extractor,
    shape_library,
)


@dataclass
class DeformConfig:
    """The task's own settings, and the loop's under ``servo`` (``loop.ServoConfig``: its
    defaults and their meaning are written there, once).

    tol_rel / tol_px: convergence when the RMS point error is at most ``tol_rel`` x rod length
      (``tol_px`` pixels with a camera); the loop's ``servo.tol`` is derived from them, in the
      observation's units, and is not set by hand.
    """

    n_targets: int = 1
    target_seed: int = 0
    target_min_change_rel: float = 0.03
    tol_rel: float = 0.004
    tol_px: float = 1.5
    servo: loop.ServoConfig = field(default_factory=loop.ServoConfig)
    fit: FitSettings = field(default_factory=FitSettings)
    diagnosis: diagnosis.DiagnosisConfig = field(default_factory=diagnosis.DiagnosisConfig)
    difficulty_edges: list[float] = field(default_factory=lambda: [0.1, 0.2, 0.4])
    plots: bool = True

    def validate(self) -> None:
        if self.n_targets < 1:
            raise ValueError(f"n_targets must be >= 1, got {self.n_targets}")
        if self.tol_rel <= 0 or self.tol_px <= 0:
            raise ValueError(f"tol_rel and tol_px must be > 0, got {self.tol_rel}, {self.tol_px}")
        if self.servo.max_steps < 1:
            raise ValueError(f"servo.max_steps must be >= 1, got {self.servo.max_steps}")
        if self.servo.tol != loop.ServoConfig.tol:
            raise ValueError("servo.tol is derived from tol_rel x rod length (tol_px with a "
                             "camera): set task.tol_rel or task.tol_px instead")
        self.servo.validate()
        self.servo.jacobian_init.validate()
        e = list(self.difficulty_edges)
        if not e or any(b <= a for a, b in zip(e[:-1], e[1:], strict=True)) or e[0] <= 0:
            raise ValueError(f"difficulty_edges must be increasing values > 0, got {e}")

    def servo_config(self, rod_length_m: float, camera: bool = False) -> loop.ServoConfig:
        """The loop's settings with the tolerance in the observation's units (px with a
        camera, else tol_rel x L in m)."""
        return dataclasses.replace(self.servo,
                                   tol=self.tol_px if camera else self.tol_rel * rod_length_m)


@dataclass
class Target:
    """One target: c* (what the controller gets), and for diagnosis only the pose r* that
    made it, the length of the straight path from the start to r* in maximal steps, whether
    that path snapped through (None where the backend cannot tell) and the initial RMS error
    / rod length."""

    c_star: np.ndarray
    r_star: np.ndarray
    path_steps: float
    path_snapped: bool | None
    initial_error_rel: float


def make_target(backend: Any, rng: np.random.Generator, obs0: Any, min_change: float,
                attempts: int = 50, extractor: Any = None,
                max_step: np.ndarray | None = None, return_home: bool = True) -> Target:
    """Move to a random reachable pose whose shape differs from the start by at least
    ``min_change`` (RMS per point, in the backend's metres where it knows the centerline),
    record c* (extracted from the frame when an ``extractor`` is given), move back.
    ``max_step`` (q,): the step limits the path length is measured in (default 1 per DOF).

    A pose that differs too little is always left by moving back, and the next draw starts
    there. With ``return_home=False`` the rod stays at the accepted target: for a caller
    that resets the backend next (``deform`` does), which saves the motion back, a
    quasi-static path as long as the one out."""
    c0 = np.asarray(obs0.centerline if obs0.centerline is not None
                    else loop.centerline_of(obs0, extractor), dtype=float)
    c0_loop = loop.centerline_of(obs0, extractor) if extractor is not None else c0
    r0 = np.asarray(obs0.r, dtype=float)
    scale = np.ones_like(r0) if max_step is None else np.asarray(max_step, dtype=float)
    L = float(backend.rod_length_m)
    for _ in range(attempts):
        r_star = np.asarray(backend.sample_r(rng), dtype=float)
        obs = backend.move_to(r_star)
        c_ref = np.asarray(obs.centerline if obs.centerline is not None
                           else loop.centerline_of(obs, extractor), dtype=float)
        c_star = loop.centerline_of(obs, extractor) if extractor is not None else c_ref
        snapped = obs.info.get("snapped")
        r_reached = np.asarray(obs.r, dtype=float)
        accept = c_ref.shape == c0.shape and metrics.rms_point_error(c_ref, c0) >= min_change
        if return_home or not accept:
            backend.move_to(r0)
        if accept:
            init = metrics.rms_point_error(c0_loop, c_star)
            unit = 1.0 if extractor is None else _px_per_rod(c0_loop, L)
            return Target(c_star, r_reached, float(np.max(np.abs(r_reached - r0) / scale)),
                          None if snapped is None else bool(snapped), init / unit / L)
    raise RuntimeError(
        f"no target differing from the start by >= {min_change:.4g} RMS per point in "
        f"{attempts} attempts: lower target_min_change_rel or widen the workspace"
    )


def _px_per_rod(c_px: np.ndarray, L: float) -> float:
    """Pixels per metre along the rod: its length in pixels over L (for errors / L)."""
    return float(np.sum(np.linalg.norm(np.diff(c_px, axis=0), axis=1))) / L


class DeformTask(Plugin):
    """Shape servoing to target shapes; see the module docstring."""

    Config = DeformConfig

    def run(self, ctx: Any) -> dict[str, float]:
        tc: DeformConfig = self.cfg
        features, finfo = fitted_features(ctx, tc.fit)
        ctx.set_tag("rodexp.features_source", finfo["features_source"])
        for k in ("gen_s", "fit_s"):
            if k in finfo:
                ctx.log_metric(f"features_{k}", finfo[k])
        backend = ctx.create("backend")
        estimator = ctx.create("estimator")
        controller = ctx.create("controller")
        planner = ctx.create("planner") if ctx.cfg.get("planner") is not None else None
        if planner is not None and ctx.cfg.planner.name == "none":
            planner = None  # the paper's local servo: J_0 at the start, as before
        extractor = observation_extractor(ctx)
        ctx.set_tag("rodexp.observation", "image" if extractor is not None else "centerline")
        unit = "px" if extractor is not None else "m"  # centerline units: T3, final_rms_*
        if isinstance(backend, RecordingBackend):  # real or simulated cell: keep the frames
            backend.set_record_dir(ctx.run_dir / "recording")
        results: list[loop.ServoResult] = []
        rows: list[dict[str, Any]] = []
        try:
            obs0 = backend.reset(seed=ctx.seed)
            L = float(backend.rod_length_m)
            servo_cfg = tc.servo_config(L, camera=extractor is not None)
            # the tolerance the loop uses (task.servo.tol is derived: tol_rel x L or tol_px)
            ctx.log_metric(f"tol_{unit}", servo_cfg.tol)
            is_ang = angular_mask(backend)
            max_step = np.where(is_ang, tc.servo.max_angular_step_rad,
                                tc.servo.max_linear_step_m)
            backend_step = backend.step_limit if isinstance(backend, PeriodLimitedBackend) else None
            if backend_step is not None and np.any(np.asarray(backend_step) < max_step - 1e-12):
                import sys

                msg = (f"the backend lets through at most {np.round(backend_step, 4).tolist()} "
                       f"per control period, less than the servo's step limit "
                       f"{np.round(max_step, 4).tolist()} (task.servo.max_linear_step_m, "
                       "max_angular_step_rad): steps are shortened; on the UR5 cell raise "
                       "backend.control_period_s (or the speed limits) to match")
                print(f"[rodexp] warning: {msg}", file=sys.stderr, flush=True)
                ctx.set_tag("rodexp.warning_step_limit", msg)
            p = loop.encode(features, loop.centerline_of(obs0, extractor)).size
            if p < backend.q:
                import sys

                msg = (f"p = {p} features < q = {backend.q} grasped DOFs: matching p features "
                       f"leaves a {backend.q - p}-dimensional family of shapes, so the servo "
                       "may stop at a shape that is not c* (the paper claims convergence to "
                       f"a neighbourhood only); features.p={backend.q} or more is safer")
                print(f"[rodexp] warning: {msg}", file=sys.stderr, flush=True)
                ctx.set_tag("rodexp.warning", msg)
            if planner is not None:
                t_lib = time.perf_counter()
                planner.fit(shape_library(ctx, tc.fit, features, max_step))
                ctx.log_metric("planner_fit_s", time.perf_counter() - t_lib)
            # the target set first: it depends on target_seed and the backend config only,
            # so every job of a sweep servoes to identical targets
            targets: list[Target] = []
            for i in range(tc.n_targets):
                obs = backend.reset(seed=ctx.seed)
                rng = np.random.default_rng([tc.target_seed, i])
                targets.append(make_target(backend, rng, obs, tc.target_min_change_rel * L,
                                           extractor=extractor, max_step=max_step,
                                           return_home=False))  # reset next
            ctx.log_dict({"c_star": [t.c_star.tolist() for t in targets]}, "targets.json")
            for i, target in enumerate(targets):
                obs = backend.reset(seed=ctx.seed)
                if planner is None:
                    J0, obs = loop.initial_jacobian(backend, features, tc.servo.jacobian_init,
                                                    p, obs, extractor=extractor)
                else:
                    J0 = None  # estimated where the planned path ends (counted steps)

                def on_step(k, row, _i=i):
                    if _i == 0:
                        ctx.log_metrics(row, step=k)

                res = loop.servo(backend, features, estimator, controller, target.c_star,
                                 servo_cfg, obs, J0, extractor=extractor, on_step=on_step,
                                 planner=planner)
                results.append(res)
                # diagnosis only: the true target pose never reaches the controller
                pose_err = float(np.max(np.abs(res.r_final - target.r_star) / max_step))
                reason = diagnosis.failure_reason(res, pose_err, tc.diagnosis)
                rows.append(self._target_row(i, target, res, reason, pose_err, L, unit,
                                             tc.difficulty_edges))
                ctx.log_metrics(
                    {"target_steps": res.steps, "target_final_T3": res.final_T3,
                     "target_converged": float(res.converged),
                     f"target_final_rms_{unit}": res.final_rms,
                     "target_initial_error_rel": target.initial_error_rel,
                     "target_reason": float(diagnosis.REASONS.index(reason))},
                    step=i,
                )
                if res.reason not in ("converged", "max_steps"):
                    ctx.log_text(f"target {i}: {res.reason}: {res.message}\n",
                                 f"failures/target_{i}.txt")
                if i == 0 and tc.plots:
                    self._plots(ctx, res, target.c_star, unit)
                    history = {k: [None if v != v else v for v in vals]  # NaN -> null
                               for k, vals in res.history.items()}
                    ctx.log_dict(
                        {"c_star": target.c_star.tolist(), "history": history,
                         "J_final": res.J.tolist()},
                        "trajectory.json",
                    )
        finally:
            backend.close()
        if rows:
            ctx.log_dict({"edges": list(tc.difficulty_edges), "targets": rows},
                         "diagnosis/targets.json")
            ctx.log_text(self._targets_table(rows), "diagnosis/targets.md")
        conv = np.array([r.converged for r in results])
        steps_conv = [r.steps for r in results if r.converged]
        step_ms = np.concatenate([r.history["step_ms"] for r in results if r.history["step_ms"]]
                                 or [np.array([np.nan])])
        return {
            "steps": float(np.median([r.steps for r in results])),
            "steps_median_converged": float(np.median(steps_conv)) if steps_conv else np.nan,
            "converged": float(conv.all()),
            "success_rate": float(conv.mean()),
            "final_T3": float(np.median([r.final_T3 for r in results])),
            f"final_rms_{unit}": float(np.median([r.final_rms for r in results])),
            "time_s": float(np.sum([r.time_s for r in results])),
            "control_step_ms": float(np.median(step_ms)),
            "extract_ms": float(np.median(np.concatenate(
                [r.history["extract_ms"] for r in results if r.history["extract_ms"]]
                or [np.array([np.nan])]))),
            "n_targets": float(len(results)),
            "n_clamped_steps": float(sum(r.n_clamped for r in results)),
            "n_bad_frames": float(sum(r.n_bad_frames for r in results)),
            "n_estimator_resets": float(sum(r.n_estimator_resets for r in results)),
            "n_limit_steps": float(sum(r.n_limit_steps for r in results)),
            "steps_plan": float(np.median([r.steps_plan for r in results])),
            "steps_explore": float(np.median([r.steps_explore for r in results])),
            "n_plans_reverted": float(sum(r.plan_reverted for r in results)),
            "n_refined": float(sum(r.refined for r in results)),
            **self._diagnosis_summary(rows, tc.difficulty_edges),
        }

    @staticmethod
    def _target_row(i: int, t: Target, res: loop.ServoResult, reason: str, pose_err: float,
                    L: float, unit: str, edges: list[float]) -> dict[str, Any]:
        return {
            "target": i,
            "reason": reason,
            "converged": bool(res.converged),
            "steps": int(res.steps),
            "steps_plan": int(res.steps_plan),
            "steps_explore": int(res.steps_explore),
            "plan_reverted": bool(res.plan_reverted),
            "refined": bool(res.refined),
            "initial_error_rel": round(t.initial_error_rel, 6),
            "difficulty": diagnosis.difficulty_bin(t.initial_error_rel, edges),
            "path_steps": round(t.path_steps, 3),
            "path_snapped": t.path_snapped,
            f"final_rms_{unit}": float(res.final_rms),
            "final_pose_error_steps": round(pose_err, 3),
            "n_clamped": int(res.n_clamped),
            "n_limit_steps": int(res.n_limit_steps),
            "n_estimator_resets": int(res.n_estimator_resets),
            "n_bad_frames": int(res.n_bad_frames),
        }

    @staticmethod
    def _diagnosis_summary(rows: list[dict[str, Any]], edges: list[float]) -> dict[str, float]:
        """Counts per reason (``n_<reason>``), success per difficulty bin
        (``success_rate_bin<k>``, ``n_targets_bin<k>``; bins of ``difficulty_edges``)."""
        out = {f"n_{r}": float(sum(row["reason"] == r for row in rows))
               for r in diagnosis.REASONS}
        for k, label in enumerate(diagnosis.difficulty_labels(edges)):
            sel = [row["converged"] for row in rows if row["difficulty"] == label]
            out[f"n_targets_bin{k}"] = float(len(sel))
            out[f"success_rate_bin{k}"] = float(np.mean(sel)) if sel else float("nan")
        snapped = [row["converged"] for row in rows if row["path_snapped"]]
        out["n_targets_snapped_path"] = float(len(snapped))
        out["success_rate_snapped_path"] = float(np.mean(snapped)) if snapped else float("nan")
        return out

    @staticmethod
    def _targets_table(rows: list[dict[str, Any]]) -> str:
        keys = list(rows[0])
        lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
        for row in rows:
            lines.append("| " + " | ".join(
                f"{v:.4g}" if isinstance(v, float) else str(v) for v in row.values()) + " |")
        return "\n".join(lines) + "\n"

    @staticmethod
    def sweep_summary(runs: list) -> str:
        """Markdown table of a sweep: one row per job, with the paper's Table 2 beside."""
        if not runs:
            return ""
        # every swept key: the params whose values differ between the jobs
        all_keys = sorted(set().union(*(r.data.params for r in runs)))
        varying = [k for k in all_keys if len({r.data.params.get(k) for r in runs}) > 1]
        varying = varying or ["estimator.name"]
        head = "| job | " + " | ".join(varying) + " | success | median steps | final T3 |"
        lines = [head, "|" + "---|" * (len(varying) + 4)]
        for r in runs:
            m, pr = r.data.metrics, r.data.params
            lines.append(
                f"| {r.data.tags.get('rodexp.job_num', '?')} | "
                + " | ".join(str(pr.get(k, "")) for k in varying)
                + f" | {m.get('success_rate', float('nan')):.2f}"
                f" | {m.get('steps_median_converged', float('nan')):.1f}"
                f" | {m.get('final_T3', float('nan')):.4g} |"
            )
        lines += ["", "Paper, Table 2 (simulation; threshold not given): steps / time to converge",
                  paper.table2_line()]
        return "\n".join(lines) + "\n"

    @staticmethod
    def _plots(ctx: Any, res: loop.ServoResult, c_star: np.ndarray, unit: str = "m") -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
        steps = np.arange(1, len(res.history["T3"]) + 1)
        axes[0].plot(steps, res.history["T3"])
        axes[0].set(xlabel="step", ylabel="T3 = ||c - c*||", yscale="log", title="T3")
        axes[1].plot(steps, res.history["u_norm"])
        axes[1].set(xlabel="step", ylabel="|u|", title="command norm")
        fig.tight_layout()
        ctx.log_figure(fig, "plots/T3_u.png")

        fig, ax = plt.subplots(figsize=(5, 5))
        n = len(res.centerlines)
        picks = sorted({0, n // 4, n // 2, (3 * n) // 4, n - 1})
        for j in picks:
            c = res.centerlines[j]
            ax.plot(c[:, 0], c[:, 1], color=plt.cm.viridis(j / max(n - 1, 1)), label=f"step {j}")
        ax.plot(c_star[:, 0], c_star[:, 1], "r--", lw=2, label="target c*")
        if unit == "px":  # image coordinates: v grows downwards
            ax.invert_yaxis()
        names = ("u (px)", "v (px)") if unit == "px" else ("x (m)", "y (m)")
        ax.set(aspect="equal", xlabel=names[0], ylabel=names[1], title="shape progress")
        ax.legend(fontsize=7)
        ctx.log_figure(fig, "plots/shape_progress.png")
