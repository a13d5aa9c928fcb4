"""The features of a servo task's run, fitted and cached, and the planner's shape library.

What ``deform``, ``validate_jacobian``, ``landscape`` and ``train_features`` share, and only
that:

* :class:`FitSettings` / :func:`fitted_features`: the features plugin of a run, fitted on
  random-motion shapes or on a dataset from ``generate`` (``fit.dataset``), or a trained model
  loaded from a file or a ``train_features`` run (``fit.model``); fits are cached under
  ``outputs/cache/features/<hash>``;
* :func:`shape_library`: the shapes those features were fitted on, with their poses (the
  planner's :class:`~rodexp.interfaces.ShapeLibrary`);
* :func:`observation_extractor`: the centerline extractor a run's loop needs (None in the
  direct path).

The building blocks (cache keys, atomic publishing, the dataset format, recording shapes
along the random motion, JSON) are the core's :mod:`rodexp.data`; a cache entry is written
into a temporary folder that is renamed into place, so parallel jobs of a sweep never see
half of one.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rodexp.data import config_key, plain_cfg, publish, random_motion_centerlines, staging_dir

CACHE_VERSION = 1  # unchanged keys for random-motion fits; dataset fits add dataset_sha256


@dataclass
class FitSettings:
    """How the features are fitted when no trained model is named.

    samples: number of centerlines from random gripper motions; seed: their seed;
    steps of at most max_linear_step_m / max_angular_step_rad between shapes;
    model: a trained model to load instead of fitting: a file written by a features plugin's
    ``save``, a ``model/`` folder, or the MLflow run id (``runs:/<id>`` or bare) of a
    ``train_features`` run (its ``model/`` artifact is downloaded into the cache). Empty: fit,
    or reuse the cache;
    packaged: when the cache has no entry, use the fit that ships with rodexp for this exact
    cache key, if there is one (:data:`PACKAGED_DIR`: today the default ``features=dae`` on the
    default sim). False: always fit here (``scripts/package_features`` uses this);
    dataset: fit on this dataset from ``generate`` (a ``.npz`` path, ``runs:/<id>`` or a bare
    run id; every shape in it is used) instead of ``samples`` random-motion shapes. Empty:
    random motions.
    backend: record the random-motion shapes (and the planner's library) on this backend
    instead of the run's, with the run's backend parameters that it knows (layout, length,
    stiffness, workspace, ...): ``backend=elastica task.fit.backend=sim`` fits on the sim
    and servoes on the Cosserat rod, sharing the sim run's cached fit. Empty: the run's.
    (``dataset`` shapes come from their own recording; ``backend`` does not apply to them.)
    """

    samples: int = 3000
    seed: int = 12345
    max_linear_step_m: float = 0.01
    max_angular_step_rad: float = 0.1
    model: str = ""
    dataset: str = ""
    backend: str = ""
    packaged: bool = True


def fit_backend_node(cfg: Any, fit: FitSettings) -> dict[str, Any]:
    """The backend config the random-motion fit runs on (:attr:`FitSettings.backend`): the
    run's, or ``{"name": fit.backend}`` plus the run's parameters that backend's schema
    accepts."""
    import dataclasses

    from rodexp import registry

    node = plain_cfg(cfg.backend)
    if not fit.backend or fit.backend == node.get("name"):
        return node
    schema = registry.config_schema("backend", fit.backend)  # unknown name: did-you-mean
    known = {f.name for f in dataclasses.fields(schema)} if schema is not None else set()
    return {"name": fit.backend, **{k: v for k, v in node.items() if k in known}}


def _cache_key(cfg: Any, fit: FitSettings, dataset_sha256: str | None = None) -> str:
    """Hash of what determines a fit: the features config and the training data. With
    ``fit.dataset`` the data is identified by the dataset's SHA-256 (so the same data named
    by path or by run id shares one entry, and a file overwritten in place gets a new one);
    otherwise by the backend config and the random-motion settings."""
    payload: dict[str, Any] = {
        "version": CACHE_VERSION,
        "features": plain_cfg(cfg.features),
    }
    if dataset_sha256 is not None:
        payload["dataset_sha256"] = dataset_sha256
    else:
        payload.update(_motion_payload(cfg, fit))
    return config_key(payload)


def _motion_payload(cfg: Any, fit: FitSettings) -> dict[str, Any]:
    """What determines the random-motion shapes of ``fit`` on this run's backend."""
    return {
        "backend": fit_backend_node(cfg, fit),
        "centerline": _camera_extractor_cfg(cfg),
        "fit_samples": fit.samples,
        "fit_seed": fit.seed,
        "max_linear_step_m": fit.max_linear_step_m,
        "max_angular_step_rad": fit.max_angular_step_rad,
    }


def _camera_extractor_cfg(cfg: Any) -> Any:
    """The centerline extractor's config when the backend observes images, else None."""
    from rodexp import registry

    backend = cfg.get("backend") or {}
    image = backend.get("observation", "centerline") == "image" or (
        backend.get("name") and getattr(registry.get_class("backend", backend["name"]),
                                        "observes_images", False)
    )
    return plain_cfg(cfg.get("centerline")) if image else None


def observation_extractor(ctx: Any) -> Any:
    """The centerline extractor this run's loop needs: None in the direct path; the
    ``centerline`` plugin when the backend delivers images (``backend.observation=image``,
    or a camera backend)."""
    from rodexp import registry

    backend = ctx.cfg.get("backend") or {}
    wants_image = backend.get("observation", "centerline") == "image"
    if not wants_image and backend.get("name"):
        # a backend that only sees through a camera (ur5) says so on its class
        wants_image = bool(getattr(registry.get_class("backend", backend["name"]),
                                   "observes_images", False))
    if not wants_image:
        return None
    if ctx.cfg.get("centerline") is None:
        raise registry.PluginConfigError(
            "backend.observation=image needs a centerline extractor: add centerline=NAME "
            f"(registered: {', '.join(registry.available('centerline'))})"
        )
    return ctx.create("centerline")


def fitted_features(ctx: Any, fit: FitSettings) -> tuple[Any, dict]:
    """The features plugin of this run, fitted.

    * ``fit.model`` set: loaded from that file / folder / train_features run (see
      :mod:`rodexp.plugins.tasks.artifacts`); its own metadata says which plugin, so the
      run's ``features`` group is not used;
    * else from the cache ``<cache_dir>/features/<key>`` (:func:`_cache_key`);
    * else, for a random-motion fit with ``fit.packaged``, the fit rodexp ships for this key
      (:data:`PACKAGED_DIR`), copied into the cache when the shapes recorded here match it;
    * else fitted on ``fit.dataset`` (all its shapes, checksum verified) or on ``fit.samples``
      fresh random-motion centerlines, and cached (written atomically).

    Returns ``(features, info)``; ``info["features_source"]`` is ``file``, ``run``,
    ``cache``, ``packaged`` or ``fitted``.
    """
    from rodexp import tracking
    from rodexp.plugins.tasks import artifacts

    uri = tracking.tracking_uri(Path(ctx.output_root))
    if fit.model:
        # [issue 19, integrity] checks N and the features overrides, logs the model's config
        features, minfo = artifacts.load_model_for_run(ctx, fit.model, uri)
        source = "file" if minfo["source"] == "path" else "run"
        info = {"features_source": source, "model_path": minfo["path"]}
        if minfo["run_id"]:
            info["model_run_id"] = minfo["run_id"]
        return features, info
    features = ctx.create("features")
    cls = type(features)
    sha = artifacts.dataset_checksum(  # [issue 19] refuses a dataset of another N / units
        fit.dataset, ctx.cache_dir, uri, expected=artifacts.expected_centerlines(ctx.cfg),
    ) if fit.dataset else None
    key = _cache_key(ctx.cfg, fit, sha)
    cache = Path(ctx.cache_dir) / "features" / key
    meta_path = cache / "meta.json"
    # [issue 19, integrity] a cache entry whose SHA256SUMS does not match is discarded, refitted
    # (a folder without meta.json, left by something else, is discarded too: no manifest)
    if cache.exists() and artifacts.verify_or_discard(cache):
        meta = json.loads(meta_path.read_text())
        return cls.load(cache / meta["model_file"]), {"features_source": "cache", "key": key}
    t0 = time.perf_counter()
    library = None
    if fit.packaged and not fit.dataset:
        packaged, library = _install_packaged(ctx, fit, key, cache, cls)
        if packaged is not None:
            return packaged, {"features_source": "packaged", "key": key,
                              "gen_s": time.perf_counter() - t0}
    if fit.dataset:
        C, _, _, dinfo = artifacts.load_dataset_ref(fit.dataset, ctx.cache_dir, uri)
        data_meta: dict[str, Any] = {"dataset": dinfo.as_dict()}
    else:
        if library is None:  # (a refused packaged fit recorded them already)
            library = _random_motion_library(ctx, fit)
        C = library["C"]
        data_meta = {"dataset": None}
    gen_s = time.perf_counter() - t0
    features.fit(C.reshape(len(C), -1))
    fit_s = time.perf_counter() - t0 - gen_s
    tmp = staging_dir(cache)
    model_path = Path(features.save(tmp / "model"))
    if library is not None:  # the fitting shapes and their poses: a planner's library
        np.savez(tmp / LIBRARY_FILE, **library)
    (tmp / "meta.json").write_text(
        json.dumps({"model_file": model_path.name, "key": key, "n": len(C),
                    "features": plain_cfg(ctx.cfg.features), **data_meta})
    )
    artifacts.write_checked(tmp)  # [issue 19, integrity] seal the entry before publishing
    publish(tmp, cache)
    info = {"features_source": "fitted", "key": key, "gen_s": gen_s, "fit_s": fit_s}
    return features, info


LIBRARY_FILE = "library.npz"

#: Fits that ship with rodexp, one folder per cache key (:func:`_cache_key`), so that the first
#: default job on a new machine does not spend half a minute fitting the default DAE. Each
#: holds the ``model`` file and ``meta.json`` of a cache entry, ``fingerprint.npz`` and a
#: ``SHA256SUMS`` manifest; ``scripts/package_features`` writes them. ``fingerprint.npz`` has
#: every :data:`FINGERPRINT_EVERY`-th fitting shape (``C``), the model's reconstruction RMS
#: on them (``rms``), and every :data:`FINGERPRINT_HEAD_EVERY`-th of the first
#: :data:`FINGERPRINT_HEAD` fitting shapes (``C_head``). The key holds the configs, not the
#: code, so a packaged fit is used only when the fitting shapes that today's code records match
#: its fingerprint (:func:`fingerprint_mismatch`): a change to the rod or the random motion makes
#: the job fit here instead, with a warning (and ``tests/test_packaged_features.py`` fails,
#: asking for a new packaged fit). ``meta.json`` also says on what platform it was fitted
#: (:func:`fit_platform`).
#:
#: The first job checks ``C_head`` only: the random motion's shapes come one after the
#: other, so its first 300 cost a tenth of all 3000 (0.27 s against 2.6 s on a 2.0 GHz AMD
#: EPYC, a third of that first job's time after ``import mlflow``), and a change of the rod or
#: of the random motion shows in them as in the whole motion (every shape moves, or the
#: grippers do). The rest of the motion, the planner's library, is then recorded when a planner
#: first needs it (:func:`shape_library`: ``<cache_dir>/library/<key>``, once per output
#: folder), not by every first job; the test suite still checks the whole motion against
#: ``C``. A packaged fingerprint without ``C_head`` (older) is checked on the whole motion.
PACKAGED_DIR = Path(__file__).resolve().parent.parent / "features" / "packaged"
FINGERPRINT_FILE = "fingerprint.npz"
FINGERPRINT_EVERY = 100
#: the head of the motion a first job records to check a packaged fit, and its stride
FINGERPRINT_HEAD = 300
FINGERPRINT_HEAD_EVERY = 10
#: largest difference (in the shapes' units: m on the sim's direct path) between a fitting
#: shape recorded here and the same shape of a packaged fit's fingerprint for the two to be
#: the same: far above the last digits another BLAS kernel changes (the rod is solved to
#: 1e-9), far below any change of the physics
FINGERPRINT_TOL = 1e-7
#: the least fraction of a fingerprint's shapes that must be the same
#: (:func:`fingerprint_mismatch`)
FINGERPRINT_MIN_SAME = 0.25


def fingerprint_mismatch(C: np.ndarray, C_fp: np.ndarray) -> str | None:
    """Why the fitting shapes recorded here, ``C (n, N, 2)`` (every
    :data:`FINGERPRINT_EVERY`-th), are not those of a packaged fit's fingerprint ``C_fp``;
    None when they are. The same means:

    * the same number of shapes and points;
    * the end points of every shape (the grippers' positions: the random motion) within
      :data:`FINGERPRINT_TOL`;
    * at least :data:`FINGERPRINT_MIN_SAME` of the shapes within :data:`FINGERPRINT_TOL`
      at every point (the rod: a change of its physics moves every shape).

    The other shapes may differ by any amount. The random motion takes the rod through
    snap-throughs, where its equilibrium leaves a fold for another branch, and which branch
    the solver lands on is decided by the last digits of the BLAS kernels: on one AMD EPYC
    (its default OpenBLAS kernels, Haswell) 3 of the default fit's 30 shapes are on other
    branches than on the Intel Xeon the fit was packaged on (by 0.30-0.41 m, about a rod
    length), 4 with ``OPENBLAS_CORETYPE=Nehalem``, 13 with ``Prescott`` and 17 with
    ``Sandybridge``, the grippers' positions equal to 2e-15 in all. Requiring every shape to
    be the same (as before) made such a machine refuse the packaged fit and spend a minute
    fitting a DAE of its own, with results of its own."""
    C, C_fp = np.asarray(C, dtype=float), np.asarray(C_fp, dtype=float)
    if C.shape != C_fp.shape or C.ndim != 3 or not len(C):
        return (f"{len(C)} fitting shapes of shape {C.shape[1:]} here, {len(C_fp)} of shape "
                f"{C_fp.shape[1:]} in the fingerprint")
    ends = float(np.max(np.abs(C[:, [0, -1]] - C_fp[:, [0, -1]])))
    if not ends <= FINGERPRINT_TOL:
        return (f"the grippers' positions in its fitting shapes and those recorded here differ "
                f"by {ends:.3g} (at most {FINGERPRINT_TOL:g} allowed): the random motion changed")
    moved = np.max(np.abs(C - C_fp).reshape(len(C), -1), axis=1)
    same = int(np.sum(moved <= FINGERPRINT_TOL))  # NaN: not the same
    if same < FINGERPRINT_MIN_SAME * len(C):
        return (f"only {same} of its {len(C)} fingerprint shapes are those recorded here "
                f"(within {FINGERPRINT_TOL:g}; at least {FINGERPRINT_MIN_SAME:.0%} must be; the "
                f"others differ by up to {float(np.max(moved)):.3g}): the rod changed")
    return None


def fit_platform() -> str:
    """What the last digits of a fit depend on, as one line: the run's ``rodexp.versions``
    line (:func:`rodexp.environment.versions_tag`: Python, the key package versions, torch
    included) with NumPy's own BLAS only (which others are loaded depends on what the process
    imported), the machine and its CPU."""
    import contextlib
    import platform

    from rodexp import environment

    blas = []
    with contextlib.suppress(ImportError):
        from threadpoolctl import threadpool_info

        blas = [lib for lib in threadpool_info() if "numpy" in str(lib.get("filepath", ""))]
    cpu = ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = " ".join(line.split(":", 1)[1].split())
                break
    return f"{environment.versions_tag(blas=blas)} machine={platform.machine()} cpu={cpu}"


def packaged_entry(key: str) -> Path | None:
    """The folder of the fit rodexp ships for cache key ``key``, or None."""
    folder = PACKAGED_DIR / key
    return folder if (folder / "meta.json").is_file() else None


def reconstruction_rms(features: Any, C: np.ndarray) -> float:
    """RMS of ``decode(encode(C)) - C`` over the shapes ``C (n, N, 2)``, in C's units."""
    X = np.asarray(C, dtype=float).reshape(len(C), -1)
    R = np.asarray(features.decode(features.encode(X)), dtype=float).reshape(X.shape)
    return float(np.sqrt(np.mean((R - X) ** 2)))


def package_fit(entry: Path, root: Path = PACKAGED_DIR) -> Path:
    """Make the features cache entry ``entry`` (a random-motion fit, with its ``library.npz``)
    a packaged fit: ``root/<key>`` with the model, ``meta.json``, ``fingerprint.npz`` and a
    manifest (:data:`PACKAGED_DIR`), replacing the folder if it is there. Returns it."""
    import shutil

    from rodexp.plugins.features.serialization import load_features
    from rodexp.plugins.tasks import artifacts

    entry = Path(entry)
    meta = json.loads((entry / "meta.json").read_text())
    if meta.get("packaged"):
        raise ValueError(f"{entry}: this entry was installed from a packaged fit; package a "
                         "fit made here (task.fit.packaged=false)")
    if meta.get("dataset") is not None or not (entry / LIBRARY_FILE).is_file():
        raise ValueError(f"{entry}: not a random-motion fit with its {LIBRARY_FILE} (a fit on "
                         "a dataset, or an entry made before libraries were kept)")
    with np.load(entry / LIBRARY_FILE) as z:
        C = np.asarray(z["C"][::FINGERPRINT_EVERY], dtype=float)
        C_head = np.asarray(z["C"][:FINGERPRINT_HEAD:FINGERPRINT_HEAD_EVERY], dtype=float)
    rms = reconstruction_rms(load_features(entry / meta["model_file"]), C)
    dest = Path(root) / meta["key"]
    tmp = staging_dir(dest)
    shutil.copyfile(entry / meta["model_file"], tmp / meta["model_file"])
    meta["platform"] = fit_platform()
    (tmp / "meta.json").write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
    np.savez(tmp / FINGERPRINT_FILE, C=C, rms=np.array(rms), C_head=C_head)
    artifacts.write_checked(tmp)
    os.chmod(tmp, 0o755)  # mkdtemp's 0o700 is not what a shipped folder should have
    if dest.exists():
        shutil.rmtree(dest)
    os.rename(tmp, dest)
    return dest


def _install_packaged(ctx: Any, fit: FitSettings, key: str, cache: Path, cls: type
                      ) -> tuple[Any, dict[str, np.ndarray] | None]:
    """The packaged fit of ``key`` (:data:`PACKAGED_DIR`), loaded, and written into the cache
    entry ``cache`` (sealed and published as a fit made here would be, marked ``packaged``)
    once the head of the random motion recorded here matches its fingerprint's ``C_head``
    (:data:`PACKAGED_DIR`); the entry holds no library then, and :func:`shape_library` records
    it when a planner needs it. A fingerprint without ``C_head`` is checked on the whole
    motion, which then goes into the entry as the planner's library.
    Returns ``(features, library)``; features is None when rodexp ships no fit for this key,
    when its files do not match their manifest, or when the shapes recorded here do not match
    its fingerprint (a warning each; the caller then fits, on ``library`` when the whole motion
    was recorded, else None)."""
    import shutil
    import sys

    from rodexp.plugins.tasks import artifacts

    src = packaged_entry(key)
    if src is None:
        return None, None

    def refuse(why: str) -> None:
        print(f"[rodexp] warning: packaged features {src}: {why}; fitting the features here "
              "instead", file=sys.stderr, flush=True)

    try:
        artifacts.verify(src, "packaged features")
        meta = json.loads((src / "meta.json").read_text())
        if meta.get("key") != key:
            raise ValueError(f"meta.json says key {meta.get('key')!r}, not {key!r}")
        with np.load(src / FINGERPRINT_FILE) as z:
            head = "C_head" in z.files
            C_fp = np.asarray(z["C_head" if head else "C"], dtype=float)
        features = cls.load(src / meta["model_file"])
    except (artifacts.IntegrityError, ValueError, OSError, KeyError) as exc:
        refuse(str(exc))
        return None, None
    if head:
        library = None
        shapes = _random_motion_library(ctx, fit, min(FINGERPRINT_HEAD, fit.samples))["C"]
        C = np.asarray(shapes, dtype=float)[::FINGERPRINT_HEAD_EVERY]
    else:
        library = _random_motion_library(ctx, fit)
        C = np.asarray(library["C"], dtype=float)[::FINGERPRINT_EVERY]
    why = fingerprint_mismatch(C, C_fp)
    if why is not None:
        refuse(f"{why} since it was packaged (scripts/package_features packages it again)")
        return None, library
    tmp = staging_dir(cache)
    shutil.copyfile(src / meta["model_file"], tmp / meta["model_file"])
    if library is not None:
        np.savez(tmp / LIBRARY_FILE, **library)
    (tmp / "meta.json").write_text(json.dumps({**meta, "packaged": True}))
    artifacts.write_checked(tmp)
    publish(tmp, cache)  # a parallel job that got there first: theirs is the same
    return features, library


def _random_motion_library(ctx: Any, fit: FitSettings, n: int | None = None
                           ) -> dict[str, np.ndarray]:
    """The random-motion shapes of ``fit`` on this run's backend (or ``fit.backend``;
    extracted from frames with a camera) with their poses: ``{"C": (n, N, 2), "R": (n, q),
    "segment": (n,), "r_start": (q,)}``; ``n`` (default ``fit.samples``): the first n of
    them (the same shapes as the first n of a longer recording)."""
    from rodexp import registry

    backend = registry.create_from_config("backend", fit_backend_node(ctx.cfg, fit))
    try:
        C, R, seg = random_motion_centerlines(
            backend, fit.samples if n is None else n, np.random.default_rng(fit.seed),
            fit.max_linear_step_m,
            fit.max_angular_step_rad, extractor=observation_extractor(ctx), with_segments=True,
        )
        r_start = np.asarray(backend.reset().r, dtype=float)
    finally:
        backend.close()
    return {"C": C, "R": R, "segment": seg, "r_start": r_start}


def shape_library(ctx: Any, fit: FitSettings, features: Any, dof_scale: np.ndarray) -> Any:
    """The planner's library (:class:`~rodexp.interfaces.ShapeLibrary`): the shapes the
    features were fitted on, each with the gripper pose that produced it, and their features.

    * random-motion fits: the fitting shapes, stored beside the model in the features cache
      entry (recorded again, from the same seed, for an entry made before libraries were);
    * ``fit.dataset``: the dataset's shapes and poses (one continuous recording);
    * ``fit.model`` (a trained model whose fitting data this run does not have), or a cache
      entry installed from a packaged fit (which holds no library: :func:`_install_packaged`):
      the random-motion shapes of ``fit.samples`` / ``fit.seed`` on this run's backend,
      cached under ``<cache_dir>/library/<key>``.

    dof_scale: (q,) the run's per-step limits (pose distances are measured in steps).
    """
    from rodexp import tracking
    from rodexp.interfaces import ShapeLibrary
    from rodexp.plugins.tasks import artifacts

    uri = tracking.tracking_uri(Path(ctx.output_root))
    if fit.dataset:
        C, R, _, _ = artifacts.load_dataset_ref(fit.dataset, ctx.cache_dir, uri)
        backend = ctx.create("backend")
        try:
            r_start = np.asarray(backend.reset().r, dtype=float)
        finally:
            backend.close()
        data = {"C": np.asarray(C, float), "R": np.asarray(R, float),
                "segment": np.zeros(len(C), dtype=np.int64), "r_start": r_start}
    else:
        # a folder sealed with a SHA256SUMS manifest (artifacts.write_checked): the features
        # cache entry (fitted_features verified it just before), or a library of its own
        folder = Path(ctx.cache_dir) / "features" / _cache_key(ctx.cfg, fit, None)
        own = bool(fit.model) or (not (folder / LIBRARY_FILE).is_file()
                                  and _installed_from_package(folder))
        if own:
            folder = Path(ctx.cache_dir) / "library" / _library_key(ctx.cfg, fit)
        path = folder / LIBRARY_FILE
        if path.is_file() and (not own or artifacts.verify_or_discard(folder, "library")):
            with np.load(path) as z:
                data = {k: z[k] for k in ("C", "R", "segment", "r_start")}
        else:
            data = _random_motion_library(ctx, fit)
            if own:  # a folder of its own, written aside and renamed into place
                tmp = staging_dir(folder)
                np.savez(tmp / LIBRARY_FILE, **data)
                artifacts.write_checked(tmp)
                publish(tmp, folder)
            elif folder.is_dir():  # a features cache entry made before libraries were kept
                tmp = folder / f".{LIBRARY_FILE}.{os.getpid()}.tmp.npz"
                np.savez(tmp, **data)
                os.replace(tmp, path)
                artifacts.write_checked(folder)
    C = np.asarray(data["C"], dtype=float)
    S = np.asarray(features.encode(C.reshape(len(C), -1)), dtype=float)
    return ShapeLibrary(C=C, R=np.asarray(data["R"], float), S=S,
                        segment=np.asarray(data["segment"]), r_start=data["r_start"],
                        dof_scale=np.asarray(dof_scale, dtype=float))


def _installed_from_package(entry: Path) -> bool:
    """Whether the features cache entry ``entry`` was installed from a packaged fit."""
    try:
        return bool(json.loads((entry / "meta.json").read_text()).get("packaged"))
    except (OSError, ValueError):
        return False


def _library_key(cfg: Any, fit: FitSettings) -> str:
    return config_key({"version": 1, **_motion_payload(cfg, fit)})
