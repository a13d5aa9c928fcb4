"""Task ``generate``: a dataset of simulated rod shapes from seeded random gripper motions.

The configured backend (the simulator; it must offer ``sample_r``) starts at its start pose
and moves quasi-statically, recording one centerline per increment:

* ``mode="targets"`` (default): random feasible targets (``backend.sample_r``) reached in
  straight lines, in increments of at most ``step_m`` / ``step_rad``;
* ``mode="walk"``: a bounded random walk, Gaussian increments with standard deviation
  ``step_m`` / ``step_rad`` per DOF, clipped at two standard deviations; an increment that
  would leave the feasible set is drawn again (up to 20 times, then the walk stays put for
  that sample).

``walks`` (default 64) independent motions of this kind run side by side, each from the
start pose with its own random stream (walk b: ``np.random.SeedSequence(seed).spawn(walks)
[b]``), and their shapes are solved together by :meth:`RodModel.solve_batch
<rodexp.plugins.backends.sim.rod.RodModel.solve_batch>` (one batched Newton step for all
walks, the scalar solver for any walk whose step fails or lands on an unstable branch:
snap-throughs). The walks are stored one after the other, walk 0 first, with their lengths
in the metadata (``walk_lengths``). Each walk is exactly the single-walk dataset of its own
seed (the same targets, increments and equilibria, to solver tolerance), but 64 walks of
625 shapes are a different *sample* than one walk of 40,000 shapes: every walk starts at the
start pose, so shapes near it are more frequent, and the workspace is covered by 64
independent chains instead of one. ``walks=1`` gives the single walk, solved one shape at a
time (the default before batching); in mode ``targets`` it is the loop's
:func:`rodexp.loop.random_target_motion` (equal increments ``delta / n``), the motion feature
fitting uses too. Datasets of rodexp <= 0.1 took each increment to the waypoint
``r + (i / n) delta`` instead: the same targets and poses to rounding (at most 1e-15 m in R,
3e-14 m in C over 400 shapes), not the same bits, so their checksums differ. What was used
is in the metadata (``task_config.walks``, ``motion``), beside the checksum.

The arrays ``C`` (M, N, 2), ``R`` (M, q) and ``ends`` (M, 2, 3) are saved as
``<run_dir>/<filename>.npz`` with a ``.json`` metadata file (format version, config, seed, code
version, SHA-256 of the arrays, layout, rod parameters) and logged as artifacts. Read them
back with :func:`rodexp.data.load_dataset` (re-exported here). :func:`generated_dataset`
makes such a dataset in-process and caches it (``train_features`` without a dataset).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rodexp.data import (
    cache_lock,
    config_key,
    load_dataset,
    plain_cfg,
    publish,
    save_dataset,
    staging_dir,
)
from rodexp.interfaces import (
    InfeasibleCommandError,
    KnownRodLength,
    Plugin,
    RodexpError,
    SamplingBackend,
    SimulatorTruth,
    angular_mask,
)
from rodexp.loop import random_target_motion

__all__ = ["GenerateTask", "load_dataset", "generate_shapes", "generate_shapes_batched",
           "GenerateSettings", "generated_dataset"]


@dataclass
class GenerateConfig:
    n_samples: int = 40000
    mode: str = "targets"  # targets | walk
    step_m: float = 0.01  # largest (targets) or typical (walk) increment between shapes
    step_rad: float = 0.05
    seed: int | None = None  # None: the run's seed (ctx.seed)
    # independent random motions solved together (batched solver, module docstring);
    # 1: one long motion solved one shape at a time (the datasets of rodexp <= 0.1)
    walks: int = 64
    filename: str = "dataset"
    progress: bool = True

    def validate(self) -> None:
        if self.n_samples < 1:
            raise ValueError(f"n_samples must be >= 1, got {self.n_samples}")
        if self.walks < 1:
            raise ValueError(f"walks must be >= 1 (1: one motion, one solve at a time), got "
                             f"{self.walks}")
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
    limits = np.where(angular_mask(backend), step_rad, step_m)
    N = np.asarray(obs.centerline).shape[0]
    C = np.empty((n_samples, N, 2))
    R = np.empty((n_samples, q))
    E = np.empty((n_samples, 2, 3))
    has_ends = isinstance(backend, SimulatorTruth)
    snaps = 0
    stuck = 0
    k = 0
    bar = tqdm(total=n_samples, desc="generate", unit="shape", disable=not progress,
               mininterval=0.5)
    motion = random_target_motion(backend, obs, rng, limits) if mode == "targets" else None
    while k < n_samples:
        if motion is not None:
            obs = next(motion)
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
        if not isinstance(backend, SamplingBackend):
            raise GenerateError(
                f"task 'generate' needs a backend with sample_r (the simulator), got "
                f"{type(backend).__name__}"
            )
        walks = min(cfg.walks, cfg.n_samples)
        t0 = time.perf_counter()
        try:
            if walks == 1:
                C, R, E, stats = generate_shapes(
                    backend, cfg.n_samples, np.random.default_rng(seed), cfg.mode, cfg.step_m,
                    cfg.step_rad, cfg.progress)
                stats["walk_lengths"] = [cfg.n_samples]
            else:
                C, R, E, stats = generate_shapes_batched(
                    backend, cfg.n_samples, seed, walks, cfg.mode, cfg.step_m, cfg.step_rad,
                    cfg.progress)
        finally:
            backend.close()
        gen_s = time.perf_counter() - t0
        meta = {
            "task": "generate",
            "task_config": dataclasses.asdict(cfg),
            "seed": seed,
            "code_version": _code_version(),
            "dof_names": list(getattr(backend, "dof_names", [])),
            "dof_is_angular": [bool(b) for b in angular_mask(backend)],
            "layout": getattr(backend.cfg, "layout", None),
            "rod": _backend_params(backend),
            "generate_s": gen_s,
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "motion": _motion_description(cfg.mode, walks),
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
            "walks": float(walks),
            "fallbacks": float(stats.get("fallbacks", math.nan)),
        }


def _motion_description(mode: str, walks: int) -> str:
    """How the samples were drawn, in words (dataset metadata ``motion``)."""
    what = ("random targets reached in straight lines" if mode == "targets"
            else "a bounded random walk")
    if walks == 1:
        return (f"one motion ({what}) from the start pose, rng = "
                "np.random.default_rng(seed), one solve at a time")
    return (f"{walks} independent motions ({what}) from the start pose, walk b with rng = "
            f"np.random.default_rng(np.random.SeedSequence(seed).spawn({walks})[b]), stored "
            "one after the other (walk_lengths); solved together (RodModel.solve_batch)")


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
    out["rod_length_m"] = backend.rod_length_m if isinstance(backend, KnownRodLength) else None
    out["n_points"] = getattr(backend, "n_points", None)
    return out


def generate_shapes_batched(
    backend: Any,
    n_samples: int,
    seed: int,
    walks: int,
    mode: str = "targets",
    step_m: float = 0.01,
    step_rad: float = 0.05,
    progress: bool = False,
    return_state: bool = False,
) -> tuple[np.ndarray, ...]:
    """``walks`` independent random motions, solved together by the batched rod solver.

    Walk ``b`` is exactly :func:`generate_shapes` on ``backend`` with the generator
    ``np.random.default_rng(np.random.SeedSequence(seed).spawn(walks)[b])`` and
    ``n_samples // walks`` samples (the first ``n_samples % walks`` walks one more): the same
    targets or increments, the same quasi-static sub-steps (the backend's ``max_step_m`` /
    ``max_step_rad``), the same solver (:meth:`RodModel.solve_batch`: the warm-started Newton
    step of ``RodModel.solve`` for every walk at once, and the scalar solver itself for any
    walk whose Newton step fails or lands on an unstable equilibrium, i.e. snap-throughs).
    Every walk starts at the backend's start pose. The walks are stored one after the other
    (walk 0's samples first).

    In mode ``targets`` each waypoint lies on the segment between two feasible poses, so
    it is feasible (the feasible set is convex) and is not checked again; in mode ``walk``
    every increment is checked with the backend's own feasibility test.

    Returns ``(C (M, N, 2), R (M, q), ends (M, 2, 3), stats)``; with ``return_state`` also
    ``theta (M, n)`` and ``mu (M, 2)`` of every sample (tests and diagnostics).
    """
    from tqdm import tqdm

    from rodexp.plugins.backends.sim.backend import SNAP_RAD

    if walks < 1 or walks > n_samples:
        raise ValueError(f"walks must be in [1, n_samples = {n_samples}], got {walks}")
    if mode not in ("targets", "walk"):
        raise ValueError(f"mode must be 'targets' or 'walk', got {mode!r}")
    obs = backend.reset()
    rod, sol0 = getattr(backend, "rod_", None), getattr(backend, "sol_", None)
    if rod is None or sol0 is None or not hasattr(rod, "solve_batch"):
        raise TypeError(
            f"batched generation (task.walks > 1) needs the sim backend's rod model, got "
            f"{type(backend).__name__}; use task.walks=1 (one walk, one solve at a time)")
    q = backend.q
    is_ang = np.asarray(backend.dof_is_angular, dtype=bool)
    limits = np.where(is_ang, step_rad, step_m)
    sub_step = np.where(is_ang, backend.cfg.max_step_rad, backend.cfg.max_step_m)
    base = np.asarray(backend.ends_, dtype=float)
    # where each grasped DOF sits in the (2, 3) end poses (ends_from_r is affine in r)
    probe = np.asarray(backend.ends_from_r(np.arange(1.0, q + 1.0), base=np.zeros((2, 3))))
    rows, cols = np.nonzero(probe)
    order = np.argsort(probe[rows, cols])
    rows, cols = rows[order], cols[order]

    def ends_of(R: np.ndarray) -> np.ndarray:
        E = np.broadcast_to(base, (R.shape[0], 2, 3)).copy()
        E[:, rows, cols] = R
        return E

    W = walks
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(W)]
    quota = np.full(W, n_samples // W)
    quota[: n_samples % W] += 1
    offset = np.concatenate([[0], np.cumsum(quota)[:-1]])
    N = np.asarray(obs.centerline).shape[0]
    C = np.empty((n_samples, N, 2))
    R = np.empty((n_samples, q))
    E = np.empty((n_samples, 2, 3))
    TH = np.empty((n_samples, rod.n)) if return_state else None
    MU = np.empty((n_samples, 2)) if return_state else None

    r = np.tile(np.asarray(obs.r, dtype=float), (W, 1))  # obs.r of each walk
    theta = np.tile(sol0.theta, (W, 1))
    mu = np.tile(sol0.mu, (W, 1))
    points = np.tile(np.asarray(obs.centerline, dtype=float), (W, 1, 1))
    k = np.zeros(W, dtype=int)  # samples recorded per walk
    # targets mode: the segment start r_seg, its target, n_seg increments, i_seg done
    r_seg, target = r.copy(), r.copy()
    n_seg = np.zeros(W, dtype=int)
    i_seg = np.zeros(W, dtype=int)
    # the increment under way (backend.apply): from r0 to r1 in n_sub sub-steps, i_sub done
    r0, r1 = r.copy(), r.copy()
    n_sub = np.zeros(W, dtype=int)
    i_sub = np.zeros(W, dtype=int)
    snapped = np.zeros(W, dtype=bool)
    snaps = stuck = fallbacks = 0
    bar = tqdm(total=n_samples, desc="generate", unit="shape", disable=not progress,
               mininterval=0.5)

    def record(idx: np.ndarray, ends: np.ndarray) -> None:
        nonlocal snaps
        j = offset[idx] + k[idx]
        C[j], R[j], E[j] = points[idx], r[idx], ends
        if return_state:
            TH[j], MU[j] = theta[idx], mu[idx]
        snaps += int(snapped[idx].sum())
        k[idx] += 1
        bar.update(int(idx.size))

    def start(idx: np.ndarray, u: np.ndarray) -> None:
        """Begin the increments u (len(idx), q) of walks idx, as backend.apply(u) would."""
        r0[idx], r1[idx] = r[idx], r[idx] + u
        n_sub[idx] = np.maximum(1, np.ceil(np.max(np.abs(u) / sub_step, axis=1) - 1e-9))
        i_sub[idx] = 0
        snapped[idx] = False

    while True:
        idle = np.flatnonzero((i_sub >= n_sub) & (k < quota))
        if idle.size == 0 and not np.any(i_sub < n_sub):
            break
        # plan the next increment of every walk that has none under way
        if mode == "targets" and idle.size:
            for b in idle[i_seg[idle] >= n_seg[idle]]:
                target[b] = np.asarray(backend.sample_r(rngs[b]), dtype=float)
                r_seg[b] = r[b]
                n_seg[b] = max(1, int(np.ceil(float(np.max(np.abs(target[b] - r_seg[b])
                                                          / limits)))))
                i_seg[b] = 0
            i_seg[idle] += 1
            frac = (i_seg[idle] / n_seg[idle])[:, None]
            waypoint = np.where((i_seg[idle] == n_seg[idle])[:, None], target[idle],
                                r_seg[idle] + frac * (target[idle] - r_seg[idle]))
            start(idle, waypoint - r[idle])
        elif idle.size:
            for b in idle:
                for _ in range(20):
                    u = np.clip(rngs[b].normal(0.0, 1.0, q), -2, 2) * limits
                    if backend._violation(r[b] + u) is None:
                        start(np.array([b]), u[None, :])
                        break
                else:
                    stuck += 1  # stays put for this sample (as generate_shapes)
                    snapped[b] = False
                    record(np.array([b]), ends_of(r[b : b + 1]))
        run = np.flatnonzero(i_sub < n_sub)
        if run.size == 0:
            continue
        i_sub[run] += 1
        frac = (i_sub[run] / n_sub[run])[:, None]
        r_run = r0[run] + frac * (r1[run] - r0[run])
        ends = ends_of(r_run)
        sol = rod.solve_batch(ends, theta[run], mu[run], backend.cfg.max_end_distance_ratio)
        theta[run], mu[run], points[run] = sol.theta, sol.mu, sol.points
        fallbacks += int(sol.fallback.sum())
        snapped[run] |= (sol.method == "descent") & (sol.jump_rad > SNAP_RAD)
        fin = i_sub[run] == n_sub[run]
        if fin.any():
            idx = run[fin]
            r[idx] = r_run[fin]
            record(idx, ends[fin])
    bar.close()
    stats = {"snaps": snaps, "walk_stuck": stuck, "fallbacks": fallbacks,
             "walk_lengths": quota.tolist()}
    if return_state:
        return C, R, E, stats, TH, MU
    return C, R, E, stats


# -- datasets generated in-process, cached ----------------------------------------------------


@dataclass
class GenerateSettings:
    """A dataset made in-process like the ``generate`` task: ``n_samples`` shapes, ``mode``
    targets | walk, increments ``step_m`` / ``step_rad``, ``seed`` (the single walk,
    :func:`generate_shapes`)."""

    n_samples: int = 10000
    mode: str = "targets"
    step_m: float = 0.01
    step_rad: float = 0.05
    seed: int = 0


def dataset_key(backend_cfg: Any, gen: GenerateSettings) -> str:
    """Hash of the backend config and the generation settings (the dataset cache key)."""
    return config_key({"version": 1, "backend": plain_cfg(backend_cfg),
                       **dataclasses.asdict(gen)})


def generated_dataset(ctx: Any, gen: GenerateSettings) -> tuple[Path, str, bool]:
    """The ``.npz`` of the dataset ``gen`` on this run's backend, from the cache
    ``<cache_dir>/datasets/<key>/dataset.npz`` or generated now (with
    :func:`generate_shapes`) and cached (used by ``train_features`` when no dataset is named).

    Parallel jobs asking for the same key wait on a file lock
    (:func:`rodexp.data.cache_lock`) while one generates; the files are written into a
    temporary folder renamed into place. Returns ``(npz path, key, generated now)``; load it
    with ``load_dataset`` (which verifies the checksum)."""
    key = dataset_key(ctx.cfg.backend, gen)
    root = Path(ctx.cache_dir) / "datasets"
    dest = root / key
    npz = dest / "dataset.npz"
    if npz.exists():
        return npz, key, False
    root.mkdir(parents=True, exist_ok=True)
    with cache_lock(root / f".{key}.lock"):
        if npz.exists():  # made by a parallel job while we waited
            return npz, key, False
        backend = ctx.create("backend")
        t0 = time.perf_counter()
        try:
            C, R, E, stats = generate_shapes(
                backend, gen.n_samples, np.random.default_rng(gen.seed), gen.mode, gen.step_m,
                gen.step_rad, progress=False,
            )
        finally:
            backend.close()
        meta = {
            "task": "train_features (in-process generate)",
            "task_config": dataclasses.asdict(gen),
            "seed": gen.seed,
            "backend": plain_cfg(ctx.cfg.backend),
            "cache_key": key,
            "generate_s": time.perf_counter() - t0,
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            **stats,
        }
        tmp = staging_dir(dest)
        save_dataset(tmp / "dataset", C, R, E, meta)
        publish(tmp, dest)
    return npz, key, True
