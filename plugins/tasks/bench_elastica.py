"""Task ``bench_elastica``: cost of the dynamic Cosserat backend and its cross-validation.

1. **Cost per control step.** A seeded random path of the grasped DOFs (``bench_sim``'s
   ``random_path``: ``n_steps`` increments of ``step_m`` / ``step_rad``) is replayed by a fresh
   elastica backend (the run's ``backend`` config when it is elastica, else the defaults) for
   each ``n_elements`` in the list and for each ``settle_tols_m`` at the configured
   resolution. Logged: ``step_ms_N<n>`` / ``step_ms_tol<i>`` (median wall time of one
   ``apply``), ``time_steps_N<n>`` (median time steps per control step), ``us_per_time_step``,
   ``dt_s``, and the exponents of step_ms in n_elements and in 1 / settle_tol.
2. **Time step.** The largest stable step, by bisection (``critical_dt_s``): from the settled
   start shape nudged by a command, undamped, a step is unstable when the speed grows past
   ``blowup_speed_mps`` within ``stability_steps`` steps. ``dt_margin`` = critical / used.
3. **Cross-validation** (``xval.py``): the static shape of both backends against the closed
   forms (clamped buckling at d / L = 0.5, 0.7, 0.9, pure-moment arcs of pi/2, pi, 3 pi/2),
   elastica in the inextensible setting (``xval_stretch_ratio``) and as configured, and what
   stretch and shear change (``stretch_ratios`` x ``shear_ratios`` at buckling 0.7).
   Markdown tables ``xval.md`` and ``cost.md``, everything in ``bench_elastica.json``;
   metrics ``xval_max_err_rel`` (worst case, inextensible) and per case.

Timing numbers depend on the machine and its load; they are logged, not asserted.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rodexp.interfaces import Plugin

__all__ = ["BenchElasticaTask", "critical_dt"]


@dataclass
class BenchElasticaConfig:
    n_steps: int = 30
    n_elements: list[int] = field(default_factory=lambda: [12, 24, 49, 99])
    settle_tols_m: list[float] = field(default_factory=lambda: [1e-5, 1e-6, 1e-7, 1e-8])
    step_m: float = 0.005
    step_rad: float = 0.03
    seed: int | None = None  # None: the run's seed
    warmup_steps: int = 2
    stability_steps: int = 3000
    blowup_speed_mps: float = 100.0
    xval: bool = True
    xval_stretch_ratio: float = 1e6
    xval_n_elements: int = 50
    stretch_ratios: list[float] = field(default_factory=lambda: [1e3, 1e4, 1e5, 1e6])
    shear_ratios: list[float] = field(default_factory=lambda: [27 / 84, 27 / 840])

    def validate(self) -> None:
        if self.n_steps < 1 or not self.n_elements or not self.settle_tols_m:
            raise ValueError("n_steps must be >= 1, n_elements and settle_tols_m non-empty")
        if any(n < 4 for n in self.n_elements):
            raise ValueError(f"every n_elements must be >= 4, got {self.n_elements}")
        if any(t <= 0 for t in self.settle_tols_m):
            raise ValueError(f"settle_tols_m must be > 0, got {self.settle_tols_m}")


def critical_dt(make_backend, u: np.ndarray, dt_used: float, steps: int = 3000,
                blowup_speed_mps: float = 100.0, iters: int = 12) -> float:
    """Largest stable time step (s), by bisection on [dt_used / 4, 8 dt_used]: the rod is
    reset (settled), the grippers make the command ``u`` in one control period undamped,
    and the step is unstable when the speed in the rod passes ``blowup_speed_mps`` (or
    becomes non-finite) within ``steps`` steps."""

    from rodexp.interfaces import SolverError

    def stable(dt: float) -> bool:
        b = make_backend(dt)
        try:
            b.reset()
        except SolverError:  # diverged while settling the start shape
            return False
        rod = b.cosserat_
        rod.nu = 0.0
        ends = b.ends_from_r(b.r + u)
        rod.set_motion(ends, b.cfg.control_period_s)
        for _ in range(max(1, steps // 100)):
            peak = rod.step(100)
            if not np.isfinite(peak) or peak > blowup_speed_mps:
                return False
        return True

    lo, hi = 0.25 * dt_used, 8.0 * dt_used
    if not stable(lo):
        return lo
    if stable(hi):
        return hi
    for _ in range(iters):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


class BenchElasticaTask(Plugin):
    """Benchmark and cross-validation of the elastica backend (module docstring)."""

    Config = BenchElasticaConfig

    def _base_cfg(self, ctx: Any):
        from rodexp.plugins.backends.elastica import ElasticaBackend

        try:
            base = ctx.create("backend")
        except Exception:  # noqa: BLE001 - no backend group: the defaults
            base = None
        if isinstance(base, ElasticaBackend):
            return base.cfg
        return ElasticaBackend.Config()

    def _replay(self, cfg, U: np.ndarray, seed: int) -> dict[str, float]:
        from rodexp.plugins.backends.elastica import ElasticaBackend

        b = ElasticaBackend(cfg)
        b.reset(seed)
        wall, tsteps, settle, unsettled, snaps = [], [], [], 0, 0
        for k, u in enumerate(U):
            t0 = time.perf_counter()
            obs = b.apply(u)
            dt = (time.perf_counter() - t0) * 1e3
            if k >= self.cfg.warmup_steps:
                wall.append(dt)
                tsteps.append(obs.info["time_steps"])
                settle.append(obs.info["settle_s"])
            unsettled += int(not obs.info["settled"])
            snaps += int(obs.info["snapped"])
        out = {"step_ms": float(np.median(wall)), "step_ms_p90": float(np.percentile(wall, 90)),
               "time_steps": float(np.median(tsteps)), "settle_s": float(np.median(settle)),
               "us_per_time_step": float(np.sum(wall) / np.sum(tsteps) * 1e3),
               "dt_s": b.dt_s, "unsettled": float(unsettled), "snaps": float(snaps)}
        b.close()
        return out

    def run(self, ctx: Any) -> dict[str, float]:
        from rodexp.plugins.backends.elastica import ElasticaBackend
        from rodexp.plugins.tasks.bench_sim import random_path

        c = self.cfg
        seed = c.seed if c.seed is not None else int(getattr(ctx, "seed", 0) or 0)
        base = self._base_cfg(ctx)
        b0 = ElasticaBackend(base)
        U = random_path(b0, c.n_steps, np.random.default_rng(seed), c.step_m, c.step_rad)
        results: dict[str, float] = {}
        per_n: dict[int, dict] = {}
        for n in c.n_elements:
            per_n[n] = self._replay(dataclasses.replace(base, n_elements=int(n)), U, seed)
            results[f"step_ms_N{n}"] = per_n[n]["step_ms"]
            results[f"time_steps_N{n}"] = per_n[n]["time_steps"]
            results[f"dt_s_N{n}"] = per_n[n]["dt_s"]
            ctx.log_metric("step_ms_by_n", per_n[n]["step_ms"], step=int(n))
        per_tol: dict[float, dict] = {}
        for i, tol in enumerate(c.settle_tols_m):
            per_tol[tol] = self._replay(dataclasses.replace(base, settle_tol_m=float(tol)), U,
                                        seed)
            results[f"step_ms_tol{i}"] = per_tol[tol]["step_ms"]
            results[f"time_steps_tol{i}"] = per_tol[tol]["time_steps"]
        here = self._replay(base, U, seed)
        results.update(step_ms=here["step_ms"], time_steps=here["time_steps"],
                       us_per_time_step=here["us_per_time_step"], dt_s=here["dt_s"],
                       unsettled=here["unsettled"])
        nn = np.array(sorted(per_n))
        if len(nn) >= 2:
            tt = np.array([per_n[n]["step_ms"] for n in nn])
            results["scaling_exponent_n"] = float(np.polyfit(np.log(nn), np.log(tt), 1)[0])
        tols = np.array(sorted(per_tol))
        if len(tols) >= 2:
            tt = np.array([per_tol[t]["step_ms"] for t in tols])
            results["scaling_exponent_log_tol"] = float(
                np.polyfit(np.log10(1.0 / tols), tt / tt.min(), 1)[0])

        # ---- the time step
        u = U[0]

        def make(dt):
            return ElasticaBackend(dataclasses.replace(base, dt_s=float(dt)))

        dt_crit = critical_dt(make, u, b0.dt_s, c.stability_steps, c.blowup_speed_mps)
        results["critical_dt_s"] = dt_crit
        results["dt_margin"] = dt_crit / b0.dt_s
        results["dt_bound_s"] = 2.0 / b0.params.omega_bound

        # ---- cross-validation
        xval_rows, stretch = [], []
        if c.xval:
            from rodexp.plugins.backends.elastica.xval import CASES, Case, run_case, stretch_rows

            worst = 0.0
            for case in CASES:
                e = run_case(case, "elastica", stretch_ratio=c.xval_stretch_ratio,
                             n_elements=c.xval_n_elements)
                d = run_case(case, "elastica", **_elastica_physics(base),
                             n_elements=c.xval_n_elements)
                s = run_case(case, "sim")
                xval_rows.append({"case": case.label, "elastica_inext": e, "elastica": d,
                                  "sim": s})
                worst = max(worst, e["max_err_rel"])
                key = case.label.replace(" ", "_").replace("/", "").replace("=", "")
                results[f"xval_{key}"] = e["max_err_rel"]
            results["xval_max_err_rel"] = worst
            stretch = stretch_rows(Case("buckling", 0.7), c.stretch_ratios, c.shear_ratios,
                                   n_elements=c.xval_n_elements)
        detail = {"seed": seed, "config": dataclasses.asdict(c),
                  "backend": dataclasses.asdict(base), "per_n_elements": per_n,
                  "per_settle_tol": {str(k): v for k, v in per_tol.items()},
                  "xval": xval_rows, "stretch_shear": stretch, "summary": results}
        try:
            ctx.log_dict(detail, "bench_elastica.json")
            ctx.log_text(self._cost_md(per_n, per_tol, results), "cost.md")
            if c.xval:
                ctx.log_text(self._xval_md(xval_rows, stretch, c), "xval.md")
        except Exception:  # noqa: BLE001 - logging must not lose the numbers
            pass
        return results

    @staticmethod
    def _cost_md(per_n, per_tol, res) -> str:
        lines = ["| n_elements | dt (s) | ms / control step | time steps / step | us / time step |",
                 "|---|---|---|---|---|"]
        for n, v in sorted(per_n.items()):
            lines.append(f"| {n} | {v['dt_s']:.3g} | {v['step_ms']:.1f} | {v['time_steps']:.0f} "
                         f"| {v['us_per_time_step']:.1f} |")
        lines += ["", "| settle_tol_m | ms / control step | time steps / step | settle (s) |",
                  "|---|---|---|---|"]
        for t, v in sorted(per_tol.items(), reverse=True):
            lines.append(f"| {t:g} | {v['step_ms']:.1f} | {v['time_steps']:.0f} | "
                         f"{v['settle_s']:.3f} |")
        lines += ["", f"time step {res['dt_s']:.3g} s, measured critical {res['critical_dt_s']:.3g}"
                  f" s (margin {res['dt_margin']:.2f}), bound 2/omega_bound "
                  f"{res['dt_bound_s']:.3g} s"]
        return "\n".join(lines) + "\n"

    @staticmethod
    def _xval_md(rows, stretch, c) -> str:
        lines = ["Largest point distance to the closed form / L (midpoint deflection / L for "
                 "buckling; closed form 0.3143 at d/L = 0.7)", "",
                 f"| case | elastica, stretch_ratio {c.xval_stretch_ratio:g} | elastica as "
                 "configured | sim | midpoint: elastica / sim |", "|---|---|---|---|---|"]
        for r in rows:
            e, d, s = r["elastica_inext"], r["elastica"], r["sim"]
            mid = (f"{e['midpoint_rel']:.4f} / {s['midpoint_rel']:.4f}"
                   if np.isfinite(e["midpoint_rel"]) else "-")
            lines.append(f"| {r['case']} | {e['max_err_rel']:.2e} | {d['max_err_rel']:.2e} | "
                         f"{s['max_err_rel']:.2e} | {mid} |")
        lines += ["", "What stretch and shear change (buckling d/L = 0.7, against the sim):", "",
                  "| stretch_ratio EA L^2/EI | shear_ratio GA/EA | deviation / L | max stretch |"
                  " max shear |", "|---|---|---|---|---|"]
        for r in stretch:
            if r.get("diverged"):
                lines.append(f"| {r['stretch_ratio']:g} | {r['shear_ratio']:.4g} | diverged | "
                             "- | - |")
                continue
            lines.append(f"| {r['stretch_ratio']:g} | {r['shear_ratio']:.4g} | "
                         f"{r['dev_rel']:.2e} | {r['max_stretch']:.2e} | {r['max_shear']:.2e} |")
        return "\n".join(lines) + "\n"


def _elastica_physics(cfg) -> dict[str, Any]:
    """The Cosserat parameters of ``cfg`` (not its layout), for the cross-validation cases."""
    keys = ("stretch_ratio", "shear_ratio", "rotary_inertia", "damping_ratio", "cfl",
            "settle_tol_m", "integrator")
    return {k: getattr(cfg, k) for k in keys}
