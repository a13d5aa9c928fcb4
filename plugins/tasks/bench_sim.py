"""Task ``bench_sim``: speed and accuracy of the rod simulator, and the paper's method beside it.

1. A seeded random path of the grasped DOFs is drawn once: ``n_steps`` increments of length
   ``step_m`` (angles ``step_rad``) whose direction drifts smoothly, reflected at the
   feasible set's boundary.
2. For each ``n_points`` in the list, a fresh sim backend (the configured one, with only
   ``n_points`` changed) replays the path with warm-started ``apply``; the median solve time
   per step is ``solve_ms_N<N>``, and ``solve_ms`` is the one at the backend's configured N
   (100 by default). ``apply_ms`` is the median wall time of a whole ``apply`` call.
3. The paper authors' model (tangent angle = linear term + ``paper_n_modes`` Fourier modes,
   SLSQP; ``rodexp.plugins.backends.sim.paper_fourier``) solves the first ``paper_steps``
   poses of the same path, warm-started from its previous coefficients:
   ``paper_solve_ms`` (median) and ``speedup`` = paper_solve_ms / (our median on those steps).
4. Accuracy against a fine reference (our model with ``(N - 1) * reference_factor + 1``
   points, warm-started along the same path, subsampled at the same arc lengths):
   ``sim_shape_error_m`` and ``paper_shape_error_m`` are the mean over steps of the mean
   point distance, ``*_max_m`` the largest point distance seen.

5. Dataset generation (the ``generate`` task's motion, mode ``targets``):
   ``generate_samples`` shapes in ``generate_walks`` walks with the batched solver
   (``generate_s`` wall time, ``generate_cpu_s`` CPU time of this process,
   ``generate_ms_per_shape``, ``generate_fallbacks``: shapes solved by the scalar fallback),
   and ``generate_scalar_samples`` shapes of the single walk solved one at a time
   (``generate_scalar_ms_per_shape``); ``generate_speedup`` is the ratio of the two per-shape
   times. ``load_avg_1min`` is the machine's load when the benchmark ended.

Timing numbers depend on the machine and its load; they are logged, not asserted.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rodexp.interfaces import Plugin, SolverError
from rodexp.plugins.backends.sim import SimBackend, node_stiffness
from rodexp.plugins.backends.sim.paper_fourier import PaperFourierSolver
from rodexp.plugins.backends.sim.rod import RodModel

__all__ = ["BenchSimTask", "random_path"]


@dataclass
class BenchSimConfig:
    n_steps: int = 400
    n_points: list[int] = field(default_factory=lambda: [50, 100, 200, 400])
    step_m: float = 0.003  # path increment of each position DOF (1-5 mm: a control step)
    step_rad: float = 0.015
    seed: int | None = None  # None: the run's seed
    paper_steps: int = 60
    paper_n_modes: int = 4
    reference_factor: int = 8
    reference_steps: int = 60  # accuracy on the first steps of the path
    warmup_steps: int = 5  # untimed steps at the start of each replay
    generate_samples: int = 40000  # shapes of the batched generate benchmark (0: skip)
    generate_walks: int = 64
    generate_scalar_samples: int = 2000  # the single walk, one solve at a time (0: skip)

    def validate(self) -> None:
        if self.n_steps < 1 or not self.n_points:
            raise ValueError("n_steps must be >= 1 and n_points non-empty")
        if any(n < 4 for n in self.n_points):
            raise ValueError(f"every n_points must be >= 4, got {self.n_points}")


def random_path(backend: SimBackend, n_steps: int, rng: np.random.Generator,
                step_m: float, step_rad: float) -> np.ndarray:
    """(n_steps, q) increments from the backend's start pose, staying feasible (r-space only:
    uses the backend's workspace and distance checks, no solve)."""
    q = backend.q
    scale = np.where(backend.dof_is_angular, step_rad, step_m)
    r = backend.r_from_ends(backend._start)
    direction = rng.normal(size=q)
    direction /= np.linalg.norm(direction)
    U = np.empty((n_steps, q))
    for k in range(n_steps):
        for _ in range(50):
            cand = direction + 0.3 * rng.normal(size=q)
            cand /= np.linalg.norm(cand)
            u = cand * scale
            if backend._violation(r + u) is None and backend._violation(r + 2 * u) is None:
                direction = cand
                break
            direction = -direction + 0.5 * rng.normal(size=q)
            direction /= np.linalg.norm(direction)
        else:
            u = np.zeros(q)
        U[k] = u
        r = r + u
    return U


class BenchSimTask(Plugin):
    """Benchmark of the sim backend (module docstring)."""

    Config = BenchSimConfig

    def _backend(self, ctx: Any, n_points: int | None = None) -> SimBackend:
        base = None
        try:
            base = ctx.create("backend")
        except Exception:  # noqa: BLE001 - no backend group: use the defaults
            base = None
        cfg = base.cfg if isinstance(base, SimBackend) else SimBackend.Config()
        if n_points is not None:
            cfg = dataclasses.replace(cfg, n_points=int(n_points))
        return SimBackend(cfg)

    def run(self, ctx: Any) -> dict[str, float]:
        c = self.cfg
        seed = c.seed if c.seed is not None else int(getattr(ctx, "seed", 0) or 0)
        rng = np.random.default_rng(seed)
        base = self._backend(ctx)
        default_n = base.n_points
        U = random_path(base, c.n_steps, rng, c.step_m, c.step_rad)
        results: dict[str, float] = {}
        per_n: dict[int, dict[str, Any]] = {}
        ends_path = None
        ours_ms_default = None
        ns = list(dict.fromkeys([*c.n_points, default_n]))
        for n in ns:
            b = self._backend(ctx, n)
            b.reset(seed)
            solve, wall, snaps, ends = [], [], 0, [b.ends_.copy()]
            for k, u in enumerate(U):
                t0 = time.perf_counter()
                obs = b.apply(u)
                dt = (time.perf_counter() - t0) * 1e3
                ends.append(b.ends_.copy())
                snaps += int(obs.info["snapped"])
                if k >= c.warmup_steps:
                    solve.append(obs.info["solve_ms"])
                    wall.append(dt)
            b.close()
            per_n[n] = {
                "solve_ms": float(np.median(solve)),
                "solve_ms_p90": float(np.percentile(solve, 90)),
                "apply_ms": float(np.median(wall)),
                "snaps": snaps,
            }
            results[f"solve_ms_N{n}"] = per_n[n]["solve_ms"]
            if n == default_n:
                ends_path = np.array(ends)
                ours_ms_default = np.array(solve)
        results["solve_ms"] = per_n[default_n]["solve_ms"]
        results["solve_ms_p90"] = per_n[default_n]["solve_ms_p90"]
        results["apply_ms"] = per_n[default_n]["apply_ms"]
        results["snaps"] = float(per_n[default_n]["snaps"])
        nn = np.array(sorted(per_n))
        if len(nn) >= 2:
            tt = np.array([per_n[n]["solve_ms"] for n in nn])
            results["scaling_exponent"] = float(np.polyfit(np.log(nn), np.log(tt), 1)[0])

        # ---- the paper's method and accuracy on the same path
        L = base.rod_length_m
        ref = RodModel(
            L,
            (default_n - 1) * c.reference_factor + 1,
            stiffness=np.interp(
                np.linspace(0, 1, (default_n - 1) * c.reference_factor + 1),
                np.linspace(0, 1, default_n),
                _node_stiffness(base),
            ),
            linear_density_kgpm=base.cfg.linear_density_kgpm,
            gravity_mps2=base.cfg.gravity_mps2,
        )
        ours = base._model()
        paper = PaperFourierSolver(L, default_n, c.paper_n_modes, stiffness=_node_stiffness(base))
        n_acc = min(len(ends_path), max(c.paper_steps, c.reference_steps) + 1)
        sol_ref = None
        sol_ours = None
        paper_ms, paper_err, paper_errmax, ours_err, ours_errmax = [], [], [], [], []
        paper_fail = 0
        for k in range(n_acc):
            e = ends_path[k]
            ends_t = (tuple(e[0]), tuple(e[1]))
            sol_ref = ref.solve(ends_t, *(() if sol_ref is None else (sol_ref.theta, sol_ref.mu)))
            sol_ours = ours.solve(
                ends_t, *(() if sol_ours is None else (sol_ours.theta, sol_ours.mu))
            )
            ref_pts = sol_ref.points[:: c.reference_factor]
            if k == 0:
                # the paper's solver starts from the least-squares fit of the reference shape
                th = np.interp(paper.s, (np.arange(ref.n) + 0.5) / ref.n, sol_ref.theta)
                paper.coef_ = paper.fit_theta(th)
            if k <= c.paper_steps:
                t0 = time.perf_counter()
                try:
                    pts = paper.solve(ends_t)
                except SolverError:
                    paper_fail += 1
                    pts = None
                dt = (time.perf_counter() - t0) * 1e3
                if k > 0:
                    paper_ms.append(dt)
                if pts is not None:
                    d = np.linalg.norm(pts - ref_pts, axis=1)
                    paper_err.append(d.mean())
                    paper_errmax.append(d.max())
            d = np.linalg.norm(sol_ours.points - ref_pts, axis=1)
            ours_err.append(d.mean())
            ours_errmax.append(d.max())
        results["paper_solve_ms"] = float(np.median(paper_ms)) if paper_ms else math.nan
        n_cmp = min(len(paper_ms), len(ours_ms_default))
        ours_cmp = (
            float(np.median(ours_ms_default[: max(n_cmp, 1)])) if n_cmp else results["solve_ms"]
        )
        results["speedup"] = results["paper_solve_ms"] / ours_cmp
        results["paper_failures"] = float(paper_fail)
        results["paper_shape_error_m"] = float(np.mean(paper_err)) if paper_err else math.nan
        results["paper_shape_error_max_m"] = float(np.max(paper_errmax)) if paper_err else math.nan
        results["sim_shape_error_m"] = float(np.mean(ours_err))
        results["sim_shape_error_max_m"] = float(np.max(ours_errmax))
        results["reference_n_points"] = float(ref.n_points)

        results.update(self._bench_generate(base.cfg, seed))

        detail = {
            "seed": seed,
            "per_n_points": {str(k): v for k, v in per_n.items()},
            "config": dataclasses.asdict(c),
            "backend": dataclasses.asdict(base.cfg),
            "summary": results,
        }
        try:
            ctx.log_dict(detail, "bench_sim.json")
        except Exception:  # noqa: BLE001 - logging must not lose the numbers
            pass
        for n, v in per_n.items():
            ctx.log_metric("solve_ms_by_n", v["solve_ms"], step=int(n))
        return results


    def _bench_generate(self, backend_cfg: Any, seed: int) -> dict[str, float]:
        """Timings of dataset generation, batched and one shape at a time (docstring, 5)."""
        import os

        from rodexp.plugins.tasks.generate import generate_shapes, generate_shapes_batched

        c = self.cfg
        out: dict[str, float] = {}
        if c.generate_samples > 0:
            walks = min(c.generate_walks, c.generate_samples)
            t0, p0 = time.perf_counter(), time.process_time()
            *_, stats = generate_shapes_batched(SimBackend(backend_cfg), c.generate_samples,
                                                seed, walks)
            out["generate_s"] = time.perf_counter() - t0
            out["generate_cpu_s"] = time.process_time() - p0
            out["generate_ms_per_shape"] = out["generate_s"] / c.generate_samples * 1e3
            out["generate_fallbacks"] = float(stats["fallbacks"])
            out["generate_walks"] = float(walks)
        if c.generate_scalar_samples > 0:
            t0 = time.perf_counter()
            generate_shapes(SimBackend(backend_cfg), c.generate_scalar_samples,
                            np.random.default_rng(seed))
            out["generate_scalar_ms_per_shape"] = (
                (time.perf_counter() - t0) / c.generate_scalar_samples * 1e3)
        if "generate_ms_per_shape" in out and "generate_scalar_ms_per_shape" in out:
            out["generate_speedup"] = (out["generate_scalar_ms_per_shape"]
                                       / out["generate_ms_per_shape"])
        out["load_avg_1min"] = float(os.getloadavg()[0])
        return out


def _node_stiffness(backend: SimBackend) -> np.ndarray:
    return backend.cfg.stiffness * node_stiffness(backend.cfg)
