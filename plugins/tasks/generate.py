"""Task ``generate``: a dataset of simulated rod shapes from seeded random gripper motions.

The configured backend (the simulator; it must offer ``sample_r``) starts at its start pose
and moves quasi-statically, recording one centerline per increment:

* ``mode="targets"`` (default): random feasible targets (``backend.sample_r``) reached in
  straight lines, in increments of at most ``step_m`` / ``step_rad``;
* ``mode="walk"``: a bounded random walk, Gaussian increments with standard deviation
  ``step_m`` / ``step_rad`` per DOF, clipped at two standard deviations; an increment that
  would leave the feasible set is drawn again (up to 20 times, then the walk stays put for
  that sample).

The arrays ``C`` (M, N, 2), ``R`` (M, q) and ``ends`` (M, 2, 3) are saved as
``<run_dir>/<filename>.npz`` with a ``.json`` metadata file (format version, config, seed, code
version, SHA-256 of the arrays, layout, rod parameters) and logged as artifacts. Read them
back with :func:`rodexp.plugins.backends.sim.dataset.load_dataset` (re-exported here).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rodexp.interfaces import InfeasibleCommandError, Plugin, RodexpError
from rodexp.plugins.backends.sim.dataset import load_dataset, save_dataset

__all__ = ["GenerateTask", "load_dataset", "generate_shapes"]


@dataclass
class GenerateConfig:
    n_samples: int = 40000
    mode: str = "targets"  # targets | walk
    step_m: float = 0.01  # largest (targets) or typical (walk) increment between shapes
    step_rad: float = 0.05
    seed: int | None = None  # None: the run's seed (ctx.seed)
    filename: str = "dataset"
    progress: bool = True

    def validate(self) -> None:
        if self.n_samples < 1:
            raise ValueError(f"n_samples must be >= 1, got {self.n_samples}")
        if self.mode not in ("targets", "walk"):
            raise ValueError(f"mode must be 'targets' or 'walk', got {self.mode!r}")
        if self.step_m <= 0 or self.step_rad <= 0:
            raise ValueError("step_m and step_rad must be > 0")


class GenerateError(RodexpError, ValueError):
    """A backend that cannot make a ``generate`` dataset."""


def check_backend(cfg: Any) -> None:
    """Refuse, before anything moves, a backend whose observations carry no centerline: the
    dataset format holds the simulator's centerlines in metres (C (M, N, 2)), which only a
    backend that knows the rod's shape delivers (``sim`` with ``observation=centerline``).
    A camera backend (``ur5``) has frames to extract pixel centerlines from instead: its
    dataset is collected with :func:`rodexp.plugins.backends.ur5.procedures.collect_dataset`."""
    from rodexp import registry

    node = cfg.get("backend") or {}
    name = node.get("name")
    try:
        cls = registry.get_class("backend", name) if name else None
    except registry.RegistryError:
        return
    if cls is not None and getattr(cls, "observes_images", False):
        raise GenerateError(
            f"task 'generate' makes simulated datasets (centerlines in metres from the rod "
            f"model) and needs backend=sim; backend={name} observes the rod only through a "
            "camera. Collect a camera dataset (pixel centerlines, usable as "
            "task.fit.dataset) with rodexp.plugins.backends.ur5.procedures.collect_dataset, "
            "or run task=generate backend=sim")


def generate_shapes(
    backend: Any,
    n_samples: int,
    rng: np.random.Generator,
    mode: str = "targets",
    step_m: float = 0.01,
    step_rad: float = 0.05,
    progress: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Run the random motion on ``backend`` (reset first). Returns ``(C, R, ends, stats)``."""
    from tqdm import tqdm

    obs = backend.reset()
    if obs.centerline is None:
        raise GenerateError(
            f"generate_shapes needs observations with a centerline (the simulator); "
            f"{type(backend).__name__} returned none (a camera backend: collect a dataset "
            "with rodexp.plugins.backends.ur5.procedures.collect_dataset)")
    q = backend.q
    is_ang = np.asarray(backend.dof_is_angular, dtype=bool)
    limits = np.where(is_ang, step_rad, step_m)
    N = np.asarray(obs.centerline).shape[0]
    C = np.empty((n_samples, N, 2))
    R = np.empty((n_samples, q))
    E = np.empty((n_samples, 2, 3))
    has_ends = hasattr(backend, "ends_from_r")
    snaps = 0
    stuck = 0
    r = np.asarray(obs.r, dtype=float)
    k = 0
    bar = tqdm(total=n_samples, desc="generate", unit="shape", disable=not progress,
               mininterval=0.5)
    target = r
    n_sub, i_sub, delta = 0, 0, np.zeros(q)
    while k < n_samples:
        if mode == "targets":
            if i_sub >= n_sub:
                target = np.asarray(backend.sample_r(rng), dtype=float)
                delta = target - r
                n_sub = max(1, int(np.ceil(float(np.max(np.abs(delta) / limits)))))
                i_sub = 0
            i_sub += 1
            waypoint = target if i_sub == n_sub else r + (i_sub / n_sub) * delta
            obs = backend.apply(waypoint - np.asarray(obs.r, dtype=float))
            if i_sub == n_sub:
                r = np.asarray(obs.r, dtype=float)
        else:
            for _ in range(20):
                try:
                    obs = backend.apply(np.clip(rng.normal(0.0, 1.0, q), -2, 2) * limits)
                    break
                except InfeasibleCommandError:
                    continue
            else:
                stuck += 1  # stay put for this sample
        snaps += int(bool(obs.info.get("snapped", False)))
        C[k] = obs.centerline
        R[k] = obs.r
        E[k] = backend.ends_from_r(obs.r) if has_ends else np.nan
        k += 1
        bar.update(1)
    bar.close()
    return C, R, E, {"snaps": snaps, "walk_stuck": stuck}


class GenerateTask(Plugin):
    """Generate and save a dataset of (centerline, gripper state) pairs (module docstring)."""

    Config = GenerateConfig

    def run(self, ctx: Any) -> dict[str, float]:
        cfg = self.cfg
        seed = cfg.seed if cfg.seed is not None else int(getattr(ctx, "seed", 0) or 0)
        check_backend(getattr(ctx, "cfg", None) or {})
        backend = ctx.create("backend")
        if not hasattr(backend, "sample_r"):
            raise GenerateError(
                f"task 'generate' needs a backend with sample_r (the simulator), got "
                f"{type(backend).__name__}"
            )
        rng = np.random.default_rng(seed)
        t0 = time.perf_counter()
        try:
            C, R, E, stats = generate_shapes(
                backend, cfg.n_samples, rng, cfg.mode, cfg.step_m, cfg.step_rad, cfg.progress
            )
        finally:
            backend.close()
        gen_s = time.perf_counter() - t0
        meta = {
            "task": "generate",
            "task_config": dataclasses.asdict(cfg),
            "seed": seed,
            "code_version": _code_version(),
            "dof_names": list(getattr(backend, "dof_names", [])),
            "dof_is_angular": [bool(b) for b in getattr(backend, "dof_is_angular", [])],
            "layout": getattr(backend.cfg, "layout", None),
            "rod": _backend_params(backend),
            "generate_s": gen_s,
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            **stats,
        }
        run_dir = Path(ctx.run_dir)
        npz_path, json_path = save_dataset(run_dir / cfg.filename, C, R, E, meta)
        ctx.log_artifact(str(npz_path))
        ctx.log_artifact(str(json_path))
        return {
            "n_samples": float(cfg.n_samples),
            "generate_s": gen_s,
            "ms_per_shape": gen_s / cfg.n_samples * 1e3,
            "snaps": float(stats["snaps"]),
        }


def _code_version() -> str | None:
    try:
        import rodexp

        return getattr(rodexp, "__version__", None)
    except Exception:  # noqa: BLE001
        return None


def _backend_params(backend: Any) -> dict:
    cfg = getattr(backend, "cfg", None)
    out = {}
    if cfg is not None and dataclasses.is_dataclass(cfg):
        out = dataclasses.asdict(cfg)
    out["rod_length_m"] = getattr(backend, "rod_length_m", None)
    out["n_points"] = getattr(backend, "n_points", None)
    return out
