"""The versioned on-disk format of simulated shape datasets (written by the ``generate`` task).

A dataset is two files side by side:

* ``<stem>.npz`` (plain ``np.savez``, no pickled objects) with arrays
  ``C`` (M, N, 2) float64 centerlines in metres, ``R`` (M, q) float64 grasped DOFs and
  ``ends`` (M, 2, 3) float64 end poses;
* ``<stem>.json`` metadata: ``format`` = ``"rodexp.sim_dataset"``, ``format_version``,
  ``sha256`` of the arrays, shapes, dof names, layout, rod parameters, the generating config,
  seed and code version.

``load_dataset`` checks all of it and fails with a clear ``DatasetError`` otherwise.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from rodexp.interfaces import RodexpError

__all__ = ["FORMAT", "FORMAT_VERSION", "DatasetError", "arrays_sha256", "save_dataset",
           "load_dataset"]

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
    json_path.write_text(json.dumps(full, indent=2, sort_keys=True, default=_json_default))
    return npz_path, json_path


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return str(obj)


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
