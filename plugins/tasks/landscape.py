"""Task ``landscape``: the feature-error landscape of a servo configuration, without servoing.

    rodexp task=landscape                                   # the default deform set-up
    rodexp -m +experiment=paper_table2 task=landscape estimator=r1 features=pca,dae \
        features.p=2,4,6                                    # beside Table 2's servo runs

It measures what decides whether the local servo (``planner=none``) reaches its targets,
with the very features a ``deform`` run of the same config servoes with and on its very
targets:

* the features come from ``fit`` exactly as in ``deform`` (same cache entry: fitted on the
  same random-motion shapes, or loaded from ``fit.model`` / fitted on ``fit.dataset``);
* the pairs are deform's targets: ``n_targets`` target poses drawn with ``target_seed`` and
  ``target_min_change_rel`` from the backend's start pose, as ``deform`` draws them;
* each pair's straight path in r from the start to the target pose is walked
  quasi-statically, its centerline recorded at most one servo step
  (``max_linear_step_m``, ``max_angular_step_rad``) apart (cached under
  ``<cache_dir>/landscape/<hash>``; it depends on the backend only).

Metrics (:mod:`rodexp.plugins.features.landscape`): ``landscape_steerable`` (share of pairs
where the feature error never rises along the path and the features' Gauss-Newton step
moves the shape towards c* at every pose of it), ``landscape_gn_cos``,
``landscape_monotone`` (share of pairs whose feature error ||s - s*|| never rises),
``landscape_monotone_c`` (the same for the shape error ||c - c*||), ``landscape_rise``,
``landscape_rank_corr``, ``landscape_n_pairs``, ``landscape_s``. Artifact
``landscape/pairs.json``: per pair (target index as in deform) its scores, so a deform run's
per-target diagnosis can be set beside it (``rodexp task=report`` does).

The keys ``n_targets``, ``target_seed``, ``target_min_change_rel`` and ``fit`` mean what
they mean in ``deform``, and ``max_linear_step_m`` / ``max_angular_step_rad`` what deform's
``task.servo.max_linear_step_m`` / ``max_angular_step_rad`` mean, so a deform preset that
sets none of deform's loop settings (``paper_table2``, ``paper_table2_dual_arm``,
``sim_to_elastica``, ``ur5_cell``) works unchanged with ``task=landscape``; one that sets
``task.servo`` (``paper_conditions``, ``tune_mpc``) is refused with the key named. Only the
simulator with centerline observations can walk the paths; other backends are refused with
a clear error.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from rodexp.interfaces import Plugin
from rodexp.plugins.features.landscape import RISE_TOL, STEER_COS, LandscapeConfig
from rodexp.plugins.tasks.common import FitSettings, fitted_features


@dataclass
class LandscapeTaskConfig:
    n_targets: int = 100  # pairs = deform's targets 0 .. n_targets - 1
    target_seed: int = 0
    target_min_change_rel: float = 0.03
    max_linear_step_m: float = 0.01  # path points at most one servo step apart
    max_angular_step_rad: float = 0.1
    min_points: int = 10  # per path, at least
    rise_tol: float = RISE_TOL  # a rise below this x the starting error is noise
    steer_cos: float = STEER_COS  # steering: cos(shape change of the GN step, c* - c) >= this
    fit: FitSettings = field(default_factory=FitSettings)

    def landscape(self) -> LandscapeConfig:
        return LandscapeConfig(
            n_pairs=self.n_targets, seed=self.target_seed,
            min_change_rel=self.target_min_change_rel,
            max_linear_step_m=self.max_linear_step_m,
            max_angular_step_rad=self.max_angular_step_rad, min_points=self.min_points,
            rise_tol=self.rise_tol, steer_cos=self.steer_cos,
        )

    def validate(self) -> None:
        if self.n_targets < 1:
            raise ValueError(f"n_targets must be >= 1, got {self.n_targets}")
        self.landscape().validate()


class LandscapeTask(Plugin):
    """Landscape scores of a run's features on its deform targets (module docstring)."""

    Config = LandscapeTaskConfig

    def run(self, ctx: Any) -> dict[str, float]:
        from rodexp.plugins.features import landscape as ls
        from rodexp.plugins.tasks.train_features import _landscape_unavailable, _plain

        tc: LandscapeTaskConfig = self.cfg
        why = _landscape_unavailable(ctx, {"source": "generated"}, {})
        if why:
            raise ValueError(f"task landscape: cannot walk paths here: {why}")
        features, finfo = fitted_features(ctx, tc.fit)
        ctx.set_tag("rodexp.features_source", finfo["features_source"])
        t0 = time.perf_counter()
        lc = tc.landscape()
        paths, made = ls.cached_paths(ctx.cache_dir, _plain(ctx.cfg.backend), lc,
                                      lambda: ctx.create("backend"))
        ctx.set_tag("rodexp.landscape", "generated" if made else "cache")
        m = ls.landscape_metrics(features, paths, lc.rise_tol, lc.steer_cos, per_pair=True)
        pairs = m.pop("pairs")
        ctx.log_dict({"target_seed": tc.target_seed,
                      "pairs": [{"target": i, "path_points": len(c), **row}
                                for i, (c, row) in enumerate(zip(paths.C, pairs, strict=True))]},
                     "landscape/pairs.json")
        out = {f"landscape_{k}": float(v) for k, v in m.items()}
        out["landscape_s"] = time.perf_counter() - t0
        return out
