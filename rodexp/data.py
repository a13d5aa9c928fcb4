"""Data on disk: the dataset format, the caches' building blocks, one JSON converter.

The one module for data that outlives a run (below every plugin; tasks and backends use it):

* **JSON**: :func:`to_jsonable` / :func:`json_default`, the one NumPy-to-JSON conversion
  (arrays to lists, NumPy scalars to Python numbers, paths to strings, OmegaConf
  containers to dicts and lists).
* **Cache entries**: :func:`config_key` (the 16-hex-digit SHA-256 of a JSON payload, the name
  of a cache entry), :func:`plain_cfg`, :func:`staging_dir` + :func:`publish` (an entry is
  written into a hidden temporary folder beside its place and renamed into place, atomic, so
  parallel jobs of a sweep never see half an entry), and :func:`cache_lock` (a
  :class:`filelock.FileLock`, for entries that parallel jobs must not build twice).
* **Datasets** (written by the ``generate`` task, the UR5's collection and the in-process
  generation of ``train_features``): two files side by side,

  - ``<stem>.npz`` (plain ``np.savez``, no pickled objects) with arrays ``C`` (M, N, 2)
    float64 centerlines (metres, or pixels for a camera dataset: ``centerline_units``),
    ``R`` (M, q) float64 grasped DOFs and ``ends`` (M, 2, 3) float64 end poses;
  - ``<stem>.json`` metadata: ``format`` = ``"rodexp.sim_dataset"``, ``format_version``,
    ``sha256`` of the arrays, shapes, dof names, layout, rod parameters, the generating
    config, seed and code version.

  :func:`load_dataset` checks all of it and fails with a clear :class:`DatasetError`
  otherwise.
* **Recording shapes**: :func:`random_motion_centerlines`, the centerlines along the loop's
  random-target motion (feature fitting, planner libraries).

References to data in MLflow runs (``runs:/<id>``, bare run ids) are resolved by
:mod:`rodexp.plugins.tasks.artifacts`.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from rodexp.interfaces import RodexpError

__all__ = [
    "FORMAT", "FORMAT_VERSION", "DatasetError", "arrays_sha256", "save_dataset", "load_dataset",
    "to_jsonable", "json_default", "config_key", "plain_cfg", "staging_dir", "publish",
    "cache_lock", "random_motion_centerlines",
]

# -- JSON ----------------------------------------------------------------------------------


def json_default(obj: Any) -> Any:
    """``json.dumps(..., default=json_default)``: what ``json`` cannot write itself, made
    plain: an array (any shape) a nested list, a NumPy scalar a Python number or bool, a
    path a string, an OmegaConf container a dict or list; anything else its ``str``."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf
    except ImportError:  # pragma: no cover - a dependency
        return str(obj)
    if isinstance(obj, DictConfig | ListConfig):
        return OmegaConf.to_container(obj, resolve=True)
    return str(obj)


def to_jsonable(obj: Any) -> Any:
    """``obj`` with every part made plain as :func:`json_default` does, recursively (dicts,
    lists and tuples kept as dicts and lists): what ``json.dumps`` writes without help."""
    if isinstance(obj, dict):
        return {k: to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if obj is None or isinstance(obj, str | int | float | bool):
        return obj
    return to_jsonable(json_default(obj))


# -- cache entries -------------------------------------------------------------------------


def plain_cfg(node: Any) -> Any:
    """An OmegaConf node as plain dicts and lists (interpolations resolved); anything else
    (a dict already, a dataclass, None) as it is."""
    from omegaconf import OmegaConf

    try:
        return OmegaConf.to_container(node, resolve=True)
    except ValueError:
        return node


def config_key(payload: dict[str, Any]) -> str:
    """The name of a cache entry: the first 16 hex digits of the SHA-256 of ``payload`` as
    JSON with sorted keys (so the same settings give the same key in every process)."""
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def staging_dir(dest: Path) -> Path:
    """A new hidden temporary folder beside ``dest`` (same file system), to write an entry
    into before :func:`publish` renames it into place."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f".{dest.name}-", dir=dest.parent))


def publish(tmp: Path, dest: Path) -> None:
    """Rename the finished folder ``tmp`` to ``dest`` (atomic); if a parallel job got there
    first, keep theirs and drop ours."""
    try:
        os.rename(tmp, dest)
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)


def cache_lock(path: Path) -> Any:
    """An exclusive lock on the file ``path`` (created if missing), held while a ``with``
    block runs: parallel jobs asking for the same entry wait while one builds it.
    :class:`filelock.FileLock` (an ``fcntl`` lock on POSIX, a ``msvcrt`` one on Windows)."""
    from filelock import FileLock

    return FileLock(str(path))


# -- recording shapes ----------------------------------------------------------------------


def random_motion_centerlines(
    backend: Any, n: int, rng: np.random.Generator, max_step_m: float, max_step_rad: float,
    extractor: Any = None, max_bad_frames: int = 10, with_segments: bool = False,
) -> tuple[np.ndarray, ...]:
    """Centerlines along a random motion through the workspace: random feasible targets
    (``backend.sample_r``) reached quasi-statically in steps of at most the given sizes
    (:func:`rodexp.loop.random_target_motion`), every intermediate shape recorded. With an
    ``extractor`` (camera observations) each centerline is extracted from the frame, in
    pixels, as the servo loop will see it.

    A frame whose centerline cannot be used (``ObservationError``: the extractor lost the
    rod) is left out and the motion goes on, as the servo loop's bad-frame policy does; more
    than ``max_bad_frames`` in a row stop with an error naming the last problem.
    Returns (C (n, N, 2), R (n, q)), and with ``with_segments`` also (n,) segment ids: a
    left-out frame starts a new segment (the recorded shapes on either side are not
    consecutive)."""
    from itertools import islice

    from rodexp.interfaces import ObservationError, angular_mask
    from rodexp.loop import centerline_of, random_target_motion

    obs = backend.reset()
    limits = np.where(angular_mask(backend), max_step_rad, max_step_m)
    C, R, seg = [], [], []
    segment, bad_in_row = 0, 0
    motion = random_target_motion(backend, obs, rng, limits)
    for obs in islice(motion, 50 * n):
        try:
            c = centerline_of(obs, extractor, previous=C[-1] if C and not bad_in_row else None)
        except ObservationError as exc:
            bad_in_row += 1
            if bad_in_row > max_bad_frames:
                raise ObservationError(
                    f"fitting the features: {bad_in_row} bad frames in a row along the random "
                    f"motion (last: {exc}); {len(C)} of {n} shapes recorded"
                ) from exc
            continue
        if bad_in_row:
            segment += 1
            bad_in_row = 0
        C.append(c)
        R.append(np.asarray(obs.r, dtype=float))
        seg.append(segment)
        if len(C) == n:
            break
    if with_segments:
        return np.array(C), np.array(R), np.array(seg, dtype=np.int64)
    return np.array(C), np.array(R)


# -- datasets ------------------------------------------------------------------------------

FORMAT = "rodexp.sim_dataset"
FORMAT_VERSION = 1
_ARRAYS = ("C", "R", "ends")


class DatasetError(RodexpError, ValueError):
    """A dataset file that is missing, of another format or version, or corrupted."""


def arrays_sha256(arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 over the named arrays in ``_ARRAYS`` order: name, shape, little-endian
    float64 bytes in C order."""
    h = hashlib.sha256()
    for name in _ARRAYS:
        if name not in arrays:
            continue
        a = np.ascontiguousarray(arrays[name], dtype="<f8")
        h.update(name.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _paths(path: str | Path) -> tuple[Path, Path]:
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".npz", ".json") else p
    return stem.with_suffix(".npz"), stem.with_suffix(".json")


def save_dataset(
    path: str | Path,
    C: np.ndarray,
    R: np.ndarray,
    ends: np.ndarray | None = None,
    meta: dict[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Write ``<stem>.npz`` and ``<stem>.json``; returns both paths."""
    npz_path, json_path = _paths(path)
    C = np.ascontiguousarray(C, dtype=np.float64)
    R = np.ascontiguousarray(R, dtype=np.float64)
    if C.ndim != 3 or C.shape[2] != 2:
        raise ValueError(f"C must have shape (M, N, 2), got {C.shape}")
    if R.ndim != 2 or R.shape[0] != C.shape[0]:
        raise ValueError(f"R must have shape (M, q) with M = {C.shape[0]}, got {R.shape}")
    arrays = {"C": C, "R": R}
    if ends is not None:
        ends = np.ascontiguousarray(ends, dtype=np.float64)
        if ends.shape != (C.shape[0], 2, 3):
            raise ValueError(f"ends must have shape (M, 2, 3), got {ends.shape}")
        arrays["ends"] = ends
    full = dict(meta or {})
    full.update(
        {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "n_samples": int(C.shape[0]),
            "n_points": int(C.shape[1]),
            "q": int(R.shape[1]),
            "shapes": {k: list(v.shape) for k, v in arrays.items()},
            "dtype": "float64",
            "units": {"C": str(full.get("centerline_units", "m")),
                      "R": "m / rad per dof_names", "ends": "m, m, rad"},
            "sha256": arrays_sha256(arrays),
            "npz_file": npz_path.name,
        }
    )
    npz_path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(npz_path, **arrays)
    json_path.write_text(json.dumps(full, indent=2, sort_keys=True, default=json_default))
    return npz_path, json_path


def _npz_problem(path: Path) -> str | None:
    """Why ``path`` is not a readable ``.npz`` (empty, text, truncated, not a zip), or None."""
    import zipfile

    size = path.stat().st_size
    if size == 0:
        return "the file is empty (0 bytes)"
    with open(path, "rb") as f:
        head = f.read(4)
    if head != b"PK\x03\x04":
        try:
            text = path.read_bytes()[:200].decode("utf-8")
            return f"a text file, not a NumPy .npz archive (it starts {text[:40]!r})"
        except UnicodeDecodeError:
            return f"not a NumPy .npz archive (no zip header; {size} bytes)"
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
    except zipfile.BadZipFile:
        return f"a truncated or damaged .npz archive ({size} bytes)"
    if bad is not None:
        return f"a damaged .npz archive (CRC error in {bad})"
    return None


def load_dataset(path: str | Path, verify: bool = True) -> tuple[np.ndarray, np.ndarray, dict]:
    """Load ``(C, R, meta)`` from ``<stem>.npz`` / ``<stem>.json`` (either path, or the stem).

    The end poses (M, 2, 3) are in the ``.npz`` as ``ends`` (``np.load(path)["ends"]``).
    Raises DatasetError when a file is missing, the format
    or version differs, shapes disagree with the metadata, or (``verify``) the checksum fails.
    """
    npz_path, json_path = _paths(path)
    if not npz_path.is_file():
        raise DatasetError(f"dataset file not found: {npz_path}"
                           + (" (it is a folder)" if npz_path.is_dir() else ""))
    if not json_path.is_file():
        problem = _npz_problem(npz_path)
        raise DatasetError(
            f"{npz_path}: " + (f"not a usable dataset: {problem}; also, " if problem else "")
            + f"its metadata file {json_path.name} (written beside it by generate) is missing: "
            "without it the dataset cannot be verified or used")
    try:
        meta = json.loads(json_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{json_path}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{json_path}: not a dataset metadata file (a JSON object)")
    if meta.get("format") != FORMAT:
        raise DatasetError(
            f"{json_path}: format {meta.get('format')!r} is not {FORMAT!r}"
        )
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise DatasetError(
            f"{json_path}: format_version {version!r} is not supported (this code reads "
            f"version {FORMAT_VERSION})"
        )
    try:
        with np.load(npz_path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in _ARRAYS if k in z.files}
    except Exception as exc:  # noqa: BLE001 - any read failure is a corrupted file
        raise DatasetError(
            f"{npz_path}: cannot be read: {_npz_problem(npz_path) or 'corrupted'} "
            f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
        ) from None
    for k in ("C", "R"):
        if k not in arrays:
            raise DatasetError(f"{npz_path}: array {k!r} missing")
    for k, a in arrays.items():
        expected = meta.get("shapes", {}).get(k)
        if expected is not None and list(a.shape) != list(expected):
            raise DatasetError(
                f"{npz_path}: array {k!r} has shape {list(a.shape)}, metadata says {expected}"
            )
    C, R = arrays["C"], arrays["R"]
    if C.ndim != 3 or C.shape[2] != 2 or R.ndim != 2 or R.shape[0] != C.shape[0]:
        raise DatasetError(f"{npz_path}: inconsistent shapes C {C.shape}, R {R.shape}")
    if verify:
        digest = arrays_sha256(arrays)
        if digest != meta.get("sha256"):
            raise DatasetError(
                f"{npz_path}: checksum mismatch (file {digest[:12]}..., metadata "
                f"{str(meta.get('sha256'))[:12]}...): the data is corrupted or was modified"
            )
    return C, R, meta
