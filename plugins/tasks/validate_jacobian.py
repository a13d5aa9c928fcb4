"""Task ``validate_jacobian``: the paper's Jacobian validation (Sec. 4.2, Fig. 2).

The gripper follows a counter-clockwise circle (the paper's is centred at (0.4, 0.4); its
radius and speed are not given, so rodexp uses ``radius_m`` = 0.05 m and ``steps_per_rev``
= 120 steps per revolution, i.e. 2.6 mm per step, and keeps both in config) while the
estimator updates J with every move. Logged per step (with step numbers):

- ``T1`` = ||s_k - s_hat_k||, s_hat_k = s_hat_{k-1} + J_{k-1} u_k (eq. 13, open-loop
  integration of the estimate along the trajectory from s_hat_0 = s_0, with the a-priori
  estimate: with the a-posteriori J_k, J_k u_k = y_k for every secant update and T1 would
  be zero by construction, see ``rodexp.metrics.t1``);
- ``T2`` = ||y_k - J_{k-1} u_k|| with the a-priori J (eq. 16; with the a-posteriori J any
  secant update makes T2 zero by construction, see ``rodexp.metrics.t2``).

Summary: ``T1_mean``, ``T2_mean``, ``T1_final``, ``T2_max``, ``n_skipped``, and
``T2_rel_mean`` = mean of T2_k / ||y_k|| (the one-step prediction error relative to the
feature change, independent of the features' scale). J_0 comes from
small exploratory moves at the circle's first point (``jacobian_init``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rodexp import loop, metrics
from rodexp.interfaces import Plugin
from rodexp.plugins.tasks.common import FitSettings, fitted_features


@dataclass
class ValidateJacobianConfig:
    """center_m: circle centre in the plane of DOFs ``dofs`` (indices into r, two linear
    DOFs); radius_m; steps_per_rev; revolutions."""

    center_m: list[float] = field(default_factory=lambda: [0.4, 0.4])
    radius_m: float = 0.05
    steps_per_rev: int = 120
    revolutions: float = 1.0
    dofs: list[int] = field(default_factory=lambda: [0, 1])
    jacobian_init: loop.JacobianInit = field(default_factory=loop.JacobianInit)
    fit: FitSettings = field(default_factory=FitSettings)
    plots: bool = True

    def validate(self) -> None:
        if len(self.center_m) != 2 or len(self.dofs) != 2:
            raise ValueError("center_m and dofs must each have 2 entries (a planar circle)")
        if self.radius_m <= 0:
            raise ValueError(f"radius_m must be > 0, got {self.radius_m}")
        if self.steps_per_rev < 8:
            raise ValueError(f"steps_per_rev must be >= 8, got {self.steps_per_rev}")
        if self.revolutions <= 0:
            raise ValueError(f"revolutions must be > 0, got {self.revolutions}")
        self.jacobian_init.validate()


class ValidateJacobianTask(Plugin):
    Config = ValidateJacobianConfig

    def run(self, ctx: Any) -> dict[str, float]:
        tc: ValidateJacobianConfig = self.cfg
        features, _ = fitted_features(ctx, tc.fit)
        backend = ctx.create("backend")
        estimator = ctx.create("estimator")
        try:
            obs = backend.reset(seed=ctx.seed)
            i, j = tc.dofs
            is_ang = np.asarray(backend.dof_is_angular, bool)
            if max(i, j) >= backend.q or is_ang[i] or is_ang[j]:
                raise ValueError(
                    f"dofs {tc.dofs} must name two linear DOFs of {list(backend.dof_names)}"
                )
            center = np.asarray(tc.center_m, float)
            n = int(round(tc.steps_per_rev * tc.revolutions))
            phi = 2 * np.pi * np.arange(n + 1) / tc.steps_per_rev  # counter-clockwise
            path = center + tc.radius_m * np.stack([np.cos(phi), np.sin(phi)], axis=1)
            r0 = np.asarray(obs.r, float).copy()
            r0[[i, j]] = path[0]
            obs = backend.move_to(r0)
            p = loop.encode(features, loop.centerline_of(obs)).size
            J0, obs = loop.initial_jacobian(backend, features, tc.jacobian_init, p, obs)
            bind = getattr(estimator, "bind", None)
            if callable(bind):
                bind(backend, features)
            estimator.reset(J0)
            s = loop.encode(features, loop.centerline_of(obs))
            s_hat = s.copy()
            T1s, T2s, T2rel, traj_s, traj_hat = [], [], [], [s], [s_hat]
            for k in range(1, n + 1):
                u = np.zeros(backend.q)
                u[[i, j]] = path[k] - path[k - 1]
                obs = backend.apply(u)
                u = np.asarray(obs.info.get("u_applied", u), float)
                s_new = loop.encode(features, loop.centerline_of(obs))
                y = s_new - s
                J_prior = estimator.J
                estimator.update(u, y)
                s_hat = s_hat + J_prior @ u  # a-priori J (metrics.t1)
                s = s_new
                T1, T2 = metrics.t1(s, s_hat), metrics.t2(y, J_prior, u)
                T1s.append(T1)
                T2s.append(T2)
                T2rel.append(T2 / max(float(np.linalg.norm(y)), 1e-300))
                traj_s.append(s)
                traj_hat.append(s_hat)
                ctx.log_metrics({"T1": T1, "T2": T2}, step=k)
        finally:
            backend.close()
        if tc.plots:
            self._plot(ctx, T1s, T2s, np.array(traj_s), np.array(traj_hat))
        return {
            "T1_mean": float(np.mean(T1s)),
            "T2_mean": float(np.mean(T2s)),
            "T1_final": float(T1s[-1]),
            "T2_max": float(np.max(T2s)),
            "T2_rel_mean": float(np.mean(T2rel)),
            "n_skipped": float(getattr(estimator, "n_skipped", 0)),
            "steps": float(n),
        }

    @staticmethod
    def _plot(ctx, T1s, T2s, S, S_hat) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
        k = np.arange(1, len(T1s) + 1)
        axes[0].plot(k, T1s)
        axes[0].set(xlabel="step", ylabel="T1", title="T1 = ||s - s_hat||")
        axes[1].plot(k, T2s)
        axes[1].set(xlabel="step", ylabel="T2", title="T2 = ||y - J_prior u||", yscale="log")
        axes[2].plot(S[:, 0], S[:, 1], label="s (measured)")
        axes[2].plot(S_hat[:, 0], S_hat[:, 1], "--", label="s_hat (J integrated)")
        axes[2].set(xlabel="s_1", ylabel="s_2", title="feature trajectory")
        axes[2].legend(fontsize=7)
        fig.tight_layout()
        ctx.log_figure(fig, "plots/T1_T2.png")

    @staticmethod
    def sweep_summary(runs: list) -> str:
        """Markdown table: mean T1 and T2 per estimator, best (lowest T2) first."""
        rows = sorted(
            runs, key=lambda r: r.data.metrics.get("T2_mean", float("inf"))
        )
        lines = ["| estimator | mean T1 | mean T2 | mean T2 / norm(y) | max T2 | skipped |",
                 "|---|---|---|---|---|---|"]
        for r in rows:
            m = r.data.metrics
            lines.append(
                f"| {r.data.params.get('estimator.name', '?')} | {m.get('T1_mean', 0):.4g} | "
                f"{m.get('T2_mean', 0):.4g} | {m.get('T2_rel_mean', 0):.3f} | "
                f"{m.get('T2_max', 0):.4g} | "
                f"{int(m.get('n_skipped', 0))} |"
            )
        lines += ["", "Paper (Fig. 2, Table 2): BFGS best, then DFP, SR1, R1."]
        return "\n".join(lines) + "\n"
