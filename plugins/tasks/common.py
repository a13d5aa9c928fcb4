"""What several tasks share: fitting (and caching) the features on random-motion shapes."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

CACHE_VERSION = 1


@dataclass
class FitSettings:
    """How the features are fitted when no trained model is named.

    samples: number of centerlines from random gripper motions; seed: their seed;
    steps of at most max_linear_step_m / max_angular_step_rad between shapes;
    model: path of a saved model to load instead (empty: fit, or reuse the cache).
    """

    samples: int = 3000
    seed: int = 12345
    max_linear_step_m: float = 0.01
    max_angular_step_rad: float = 0.1
    model: str = ""


def _plain_cfg(node: Any) -> Any:
    from omegaconf import OmegaConf

    try:
        return OmegaConf.to_container(node, resolve=True)
    except ValueError:
        return node


def random_motion_centerlines(
    backend: Any, n: int, rng: np.random.Generator, max_step_m: float, max_step_rad: float
) -> tuple[np.ndarray, np.ndarray]:
    """Centerlines along a random motion through the workspace: random feasible targets
    (``backend.sample_r``) reached quasi-statically in steps of at most the given sizes,
    every intermediate shape recorded. Returns (C (n, N, 2), R (n, q))."""
    obs = backend.reset()
    is_ang = np.asarray(backend.dof_is_angular, dtype=bool)
    limits = np.where(is_ang, max_step_rad, max_step_m)
    C, R = [], []
    r = np.asarray(obs.r, dtype=float)
    while len(C) < n:
        target = np.asarray(backend.sample_r(rng), dtype=float)
        delta = target - r
        n_sub = max(1, int(np.ceil(np.max(np.abs(delta) / limits))))
        for _ in range(n_sub):
            obs = backend.apply(delta / n_sub)
            C.append(np.asarray(obs.centerline, dtype=float))
            R.append(np.asarray(obs.r, dtype=float))
            if len(C) >= n:
                break
        r = np.asarray(obs.r, dtype=float)
    return np.array(C), np.array(R)


def _cache_key(cfg: Any, fit: FitSettings) -> str:
    payload = {
        "version": CACHE_VERSION,
        "backend": _plain_cfg(cfg.backend),
        "features": _plain_cfg(cfg.features),
        "fit_samples": fit.samples,
        "fit_seed": fit.seed,
        "max_linear_step_m": fit.max_linear_step_m,
        "max_angular_step_rad": fit.max_angular_step_rad,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def fitted_features(ctx: Any, fit: FitSettings) -> tuple[Any, dict]:
    """The features plugin of this run, fitted: loaded from ``fit.model`` (a file written by
    the plugin's ``save``; its own metadata says which plugin), from the cache, or fitted on
    fresh random-motion centerlines and cached (written atomically)."""
    if fit.model:
        from rodexp.plugins.features.serialization import load_features

        return load_features(fit.model), {"features_source": "file"}
    features = ctx.create("features")
    cls = type(features)
    key = _cache_key(ctx.cfg, fit)
    cache = Path(ctx.cache_dir) / "features" / key
    meta_path = cache / "meta.json"
    if meta_path.exists():
        meta = json.loads(meta_path.read_text())
        return cls.load(cache / meta["model_file"]), {"features_source": "cache", "key": key}
    t0 = time.perf_counter()
    backend = ctx.create("backend")
    try:
        C, _ = random_motion_centerlines(
            backend,
            fit.samples,
            np.random.default_rng(fit.seed),
            fit.max_linear_step_m,
            fit.max_angular_step_rad,
        )
    finally:
        backend.close()
    gen_s = time.perf_counter() - t0
    features.fit(C.reshape(len(C), -1))
    fit_s = time.perf_counter() - t0 - gen_s
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{key}-", dir=cache.parent))
    model_path = Path(features.save(tmp / "model"))
    (tmp / "meta.json").write_text(
        json.dumps({"model_file": model_path.name, "key": key, "n": len(C),
                    "features": _plain_cfg(ctx.cfg.features)})
    )
    try:
        os.rename(tmp, cache)  # atomic: a parallel job that lost the race keeps its own copy
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
    return features, {"features_source": "fitted", "key": key, "gen_s": gen_s, "fit_s": fit_s}
