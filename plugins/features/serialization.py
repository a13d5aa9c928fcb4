"""Safe files for fitted feature models: no pickle anywhere.

Every file carries JSON metadata::

    {"format": "rodexp.features", "version": 1, "plugin": "pca" | "dae",
     "config": {...}, "n_points": N, "p": p, ...plugin extras, "sha256": "<hex>"}

``sha256`` seals the content: it is the SHA-256 of the metadata (canonical JSON, without
``sha256`` itself) and of every array (sorted by name: name, dtype, shape, C-order bytes),
see :func:`content_sha256`. ``load`` recomputes it from what it read and refuses a file whose
content differs (a flipped bit that the container format did not notice, an edited array),
naming the file. A file without ``sha256`` (written before rodexp sealed its files) is loaded
with a warning that it could not be verified.

- PCA: one ``.npz`` (``numpy.savez``; read with ``allow_pickle=False``), arrays plus the
  metadata as a JSON string in the array ``meta``.
- DAE: one torch file ``{"meta": <JSON string>, "state_dict": {...}, "arrays": {...}}``
  written with ``torch.save`` and read with ``torch.load(..., weights_only=True)``, which only
  rebuilds tensors and plain containers, never arbitrary objects.

:func:`load_features` opens either kind by reading the metadata.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from rodexp.interfaces import RodexpError

FORMAT = "rodexp.features"
FORMAT_VERSION = 1
SUPPORTED_VERSIONS = (1,)


class FeaturesFileError(RodexpError, ValueError):
    """A saved model that cannot be loaded: wrong format, version, plugin, array shape or
    checksum, or a file that is empty, truncated or not a features file at all."""


class UnverifiedFileWarning(UserWarning):
    """A features file without a checksum was loaded (it could not be verified)."""


def _unreadable(path: Any, kind: str, exc: BaseException) -> FeaturesFileError:
    """The error for a file the container format cannot read, naming the file and saying
    whether it is empty, missing or damaged."""
    p = Path(path)
    if not p.exists():
        why = "no such file"
    elif p.is_dir():
        why = "it is a folder, not a file"
    elif p.stat().st_size == 0:
        why = "the file is empty (0 bytes)"
    else:
        why = (f"truncated, corrupted or not a features file at all ({p.stat().st_size} "
               f"bytes; {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})")
    return FeaturesFileError(f"{path}: cannot read this {kind} features file: {why}")


def make_meta(plugin: str, config: dict[str, Any], **extra: Any) -> dict[str, Any]:
    meta = {"format": FORMAT, "version": FORMAT_VERSION, "plugin": plugin, "config": config}
    meta.update(extra)
    return meta


def check_meta(meta: Any, plugin: str | None, path: Any) -> dict[str, Any]:
    """Check format, version and (if given) plugin name; return the metadata dict."""
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise FeaturesFileError(f"{path}: not a rodexp features file (no {FORMAT!r} metadata)")
    version = meta.get("version")
    if version not in SUPPORTED_VERSIONS:
        raise FeaturesFileError(
            f"{path}: features file version {version!r} is not supported; this rodexp reads "
            f"version(s) {', '.join(map(str, SUPPORTED_VERSIONS))}"
        )
    if plugin is not None and meta.get("plugin") != plugin:
        raise FeaturesFileError(
            f"{path}: file holds features {meta.get('plugin')!r}, cannot load it as {plugin!r}"
        )
    return meta


def content_sha256(meta: dict[str, Any], arrays: dict[str, Any]) -> str:
    """SHA-256 of a features file's content: the metadata as canonical JSON (sorted keys, no
    ``sha256`` entry) then, sorted by name, each array's name, dtype, shape and C-order bytes.
    ``arrays`` holds NumPy arrays or torch tensors (CPU)."""
    h = hashlib.sha256()
    clean = {k: v for k, v in meta.items() if k != "sha256"}
    h.update(json.dumps(clean, sort_keys=True, separators=(",", ":")).encode())
    for name in sorted(arrays):
        a = arrays[name]
        if hasattr(a, "detach"):  # a torch tensor
            a = a.detach().cpu().numpy()
        a = np.ascontiguousarray(a)
        h.update(b"\0" + str(name).encode() + b"\0" + a.dtype.str.encode() + b"\0")
        h.update(str(tuple(a.shape)).encode() + b"\0")
        h.update(a.tobytes())
    return h.hexdigest()


def seal(meta: dict[str, Any], arrays: dict[str, Any]) -> dict[str, Any]:
    """``meta`` with its ``sha256`` entry set (what :meth:`save` writes)."""
    out = {k: v for k, v in meta.items() if k != "sha256"}
    out["sha256"] = content_sha256(out, arrays)
    return out


def verify_sha256(meta: dict[str, Any], arrays: dict[str, Any], path: Any) -> None:
    """Refuse a file whose content does not match its ``sha256`` (FeaturesFileError naming the
    file); warn about a file that has none (written by an older rodexp)."""
    recorded = meta.get("sha256")
    if recorded is None:
        warnings.warn(
            f"{path}: this features file has no checksum (written by an older rodexp), so its "
            "integrity cannot be verified; save it again (or retrain) to seal it",
            UnverifiedFileWarning, stacklevel=3,
        )
        return
    actual = content_sha256(meta, arrays)
    if actual != recorded:
        raise FeaturesFileError(
            f"{path}: checksum mismatch (content {actual[:12]}..., recorded "
            f"{str(recorded)[:12]}...): the file is corrupted or was modified; do not use it "
            "(retrain it, or download it again from its train_features run)"
        )


def check_shape(name: str, arr: Any, expected: tuple[int, ...], path: Any) -> None:
    shape = tuple(arr.shape)
    if shape != tuple(expected):
        raise FeaturesFileError(
            f"{path}: array {name!r} has shape {shape}, expected {tuple(expected)} from the "
            "file's metadata (corrupt or edited file)"
        )


def save_npz(path: str | Path, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Path:
    """Write ``arrays`` and ``meta`` (as JSON) to ``path`` (``.npz`` is appended if missing)."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    if "meta" in arrays:
        raise ValueError("'meta' is reserved for the metadata")
    np.savez(path, meta=np.array(json.dumps(meta)), **arrays)
    return path


def read_npz(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a file written by :func:`save_npz` without pickle."""
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}  # reads every entry: zip CRCs are checked here
    except Exception as exc:  # noqa: BLE001 - BadZipFile, EOFError, OSError, ValueError, ...
        raise _unreadable(path, ".npz", exc) from None
    if "meta" not in data:
        raise FeaturesFileError(f"{path}: not a rodexp features file (no 'meta' entry)")
    try:
        meta = json.loads(str(data.pop("meta")))
    except json.JSONDecodeError as exc:
        raise FeaturesFileError(f"{path}: metadata is not valid JSON: {exc}") from None
    return meta, data


def read_torch(path: str | Path) -> dict[str, Any]:
    """Read a torch features file with ``weights_only=True``; return its payload dict."""
    import torch

    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling refusal or I/O error
        if Path(path).is_file() and Path(path).stat().st_size > 0 and "weights_only" in str(exc):
            raise FeaturesFileError(
                f"{path}: cannot read as a rodexp torch features file (weights_only=True): "
                f"{type(exc).__name__}: {str(exc).splitlines()[0]}"
            ) from None
        raise _unreadable(path, "torch (read with weights_only=True)", exc) from None
    if not isinstance(payload, dict) or "meta" not in payload:
        raise FeaturesFileError(f"{path}: not a rodexp features file (no 'meta' entry)")
    try:
        payload["meta"] = json.loads(payload["meta"])
    except (TypeError, json.JSONDecodeError) as exc:
        raise FeaturesFileError(f"{path}: metadata is not valid JSON: {exc}") from None
    return payload


def load_features(path: str | Path) -> Any:
    """Load any saved feature model (PCA ``.npz`` or DAE torch file) by its metadata; the
    plugin's ``load`` verifies shapes and the checksum."""
    path = Path(path)
    if not path.is_file():
        raise _unreadable(path, "features", FileNotFoundError(str(path)))
    if path.suffix == ".npz":
        meta, _ = read_npz(path)
    else:
        meta = read_torch(path)["meta"]
    check_meta(meta, None, path)
    from rodexp import registry

    cls = registry.get_class("features", meta["plugin"])
    obj = cls.load(path)
    obj.plugin_name = meta["plugin"]
    return obj
