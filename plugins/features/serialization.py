"""Safe files for fitted feature models: no pickle anywhere.

Every file carries JSON metadata::

    {"format": "rodexp.features", "version": 1, "plugin": "pca" | "dae",
     "config": {...}, "n_points": N, "p": p, ...plugin extras}

- PCA: one ``.npz`` (``numpy.savez``; read with ``allow_pickle=False``), arrays plus the
  metadata as a JSON string in the array ``meta``.
- DAE: one torch file ``{"meta": <JSON string>, "state_dict": {...}, "arrays": {...}}``
  written with ``torch.save`` and read with ``torch.load(..., weights_only=True)``, which only
  rebuilds tensors and plain containers, never arbitrary objects.

:func:`load_features` opens either kind by reading the metadata.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from rodexp.interfaces import RodexpError

FORMAT = "rodexp.features"
FORMAT_VERSION = 1
SUPPORTED_VERSIONS = (1,)


class FeaturesFileError(RodexpError, ValueError):
    """A saved model that cannot be loaded: wrong format, version, plugin or array shape."""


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
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError) as exc:
        raise FeaturesFileError(
            f"{path}: cannot read as a rodexp .npz features file: {exc}"
        ) from None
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
        raise FeaturesFileError(
            f"{path}: cannot read as a rodexp torch features file (weights_only=True): "
            f"{type(exc).__name__}: {exc}"
        ) from None
    if not isinstance(payload, dict) or "meta" not in payload:
        raise FeaturesFileError(f"{path}: not a rodexp features file (no 'meta' entry)")
    try:
        payload["meta"] = json.loads(payload["meta"])
    except (TypeError, json.JSONDecodeError) as exc:
        raise FeaturesFileError(f"{path}: metadata is not valid JSON: {exc}") from None
    return payload


def load_features(path: str | Path) -> Any:
    """Load any saved feature model (PCA ``.npz`` or DAE torch file) by its metadata."""
    path = Path(path)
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
