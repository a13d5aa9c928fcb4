"""Resolving references to datasets and trained models: a path, or an MLflow run.

A *reference* is a string a user types in a config:

* a path to a file (``outputs/runs/.../dataset.npz``, ``.../model/features.npz``) or to a
  ``model/`` folder downloaded from a ``train_features`` run;
* ``runs:/<run_id>`` or a bare MLflow run id (``0a1b...``) of a ``generate`` run (its
  ``<name>.npz`` + ``<name>.json`` dataset artifacts) or of a ``train_features`` run (its
  ``model/`` artifact: the plugin's own pickle-free file plus ``model/meta.json``).

Artifacts of a run are downloaded once with MLflow's client into
``<cache_dir>/mlflow/<run_id>/`` (atomically: into a temporary folder, then renamed) and
reused afterwards. Datasets are verified with
:func:`rodexp.plugins.backends.sim.dataset.load_dataset` (format, shapes, SHA-256) every time
they are loaded; models are opened with
:func:`rodexp.plugins.features.serialization.load_features`, which never unpickles.

Errors say what was wrong: ``MLflow run 1234 has no artifact model/: is it a train_features
run?``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rodexp.interfaces import RodexpError

MODEL_DIR = "model"
MODEL_META = "meta.json"
MODEL_FORMAT = "rodexp.trained_features"
MODEL_FORMAT_VERSION = 1

_RUN_ID = re.compile(r"^[A-Za-z0-9_-]+$")


class ArtifactError(RodexpError, ValueError):
    """A reference that names no readable file and no suitable MLflow run."""


@dataclass(frozen=True)
class Reference:
    """A parsed reference: ``kind`` is ``"path"`` or ``"run"``; ``value`` the path or run id."""

    kind: str
    value: str
    text: str

    @property
    def run_id(self) -> str | None:
        return self.value if self.kind == "run" else None


def parse_reference(text: str, what: str) -> Reference:
    """``runs:/<id>[/...]`` or a bare run id -> run; an existing path (or anything with a
    path separator or a file suffix) -> path. ``what`` names the reference in errors."""
    text = str(text).strip()
    if not text:
        raise ArtifactError(f"{what}: empty reference")
    if text.startswith("runs:/"):
        run_id = text[len("runs:/"):].strip("/").split("/")[0]
        if not run_id:
            raise ArtifactError(f"{what}: {text!r} names no run id (expected runs:/<run_id>)")
        return Reference("run", run_id, text)
    path = Path(text).expanduser()
    if path.exists():
        return Reference("path", str(path.resolve()), text)
    if _RUN_ID.match(text) and not path.suffix:
        return Reference("run", text, text)
    raise ArtifactError(
        f"{what}: {text!r} is neither an existing file nor an MLflow run id "
        "(give a path, runs:/<run_id> or a bare run id)"
    )


# -- MLflow --------------------------------------------------------------------------------


def _client(uri: str | None):
    from mlflow.tracking import MlflowClient

    from rodexp import tracking

    uri = uri or tracking.tracking_uri()
    return MlflowClient(tracking_uri=uri), uri


def get_run(run_id: str, uri: str | None = None) -> Any:
    """The MLflow run ``run_id``; ArtifactError if the store does not hold it."""
    client, uri = _client(uri)
    try:
        return client.get_run(run_id)
    except Exception as exc:  # noqa: BLE001 - MlflowException (not found, malformed id)
        raise ArtifactError(
            f"MLflow run {run_id} not found in the tracking store {uri} "
            f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); "
            "set MLFLOW_TRACKING_URI or paths.output_root to the store that holds it"
        ) from None


def _task_of(run: Any) -> str:
    tags = run.data.tags
    return tags.get("rodexp.task") or run.data.params.get("task.name") or "?"


def list_artifacts(run_id: str, path: str | None = None, uri: str | None = None) -> list[Any]:
    client, _ = _client(uri)
    return list(client.list_artifacts(run_id, path))


def download(run_id: str, artifact_path: str, cache_dir: str | Path,
             uri: str | None = None) -> Path:
    """Download ``artifact_path`` (a file or folder) of run ``run_id`` into
    ``<cache_dir>/mlflow/<run_id>/<artifact_path>`` once; return the local path.

    Atomic: the download goes to a temporary folder that is renamed into place, so a
    parallel job sees either nothing or the complete download."""
    client, _ = _client(uri)
    dest_root = Path(cache_dir) / "mlflow" / run_id
    dest = dest_root / artifact_path
    if dest.exists():
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".dl-", dir=dest.parent))
    try:
        quiet = {"MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR": "false"}
        saved = {k: os.environ.get(k) for k in quiet}
        os.environ.update(quiet)
        try:
            local = Path(client.download_artifacts(run_id, artifact_path, str(tmp)))
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        try:
            os.rename(local, dest)
        except OSError:
            if not dest.exists():  # not a lost race: a real error
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return dest


# -- datasets ------------------------------------------------------------------------------


@dataclass
class DatasetInfo:
    """Where a dataset came from: ``source`` (path / run / generated), ``ref`` (as given),
    ``run_id``, ``path`` (local .npz), ``sha256`` (from its metadata, verified on load)."""

    source: str
    ref: str
    path: str
    sha256: str
    n_samples: int
    n_points: int
    run_id: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _dataset_files(run: Any, uri: str | None) -> str:
    """The stem of the dataset artifact of a generate run (``dataset`` by default)."""
    names = {a.path for a in list_artifacts(run.info.run_id, None, uri) if not a.is_dir}
    preferred = run.data.params.get("task.filename")
    stems = [n[:-4] for n in sorted(names) if n.endswith(".npz") and n[:-4] + ".json" in names]
    if preferred in stems:
        return preferred
    if not stems:
        raise ArtifactError(
            f"MLflow run {run.info.run_id} has no dataset artifact (<name>.npz with its "
            f"<name>.json): is it a generate run? (its task: {_task_of(run)})"
        )
    return stems[0]


def dataset_path(ref: str, cache_dir: str | Path, uri: str | None = None) -> tuple[Path, Reference]:
    """Local ``.npz`` path of the dataset ``ref`` (downloaded into the cache for a run)."""
    r = parse_reference(ref, "dataset")
    if r.kind == "path":
        path = Path(r.value)
        if path.is_dir():
            npz = sorted(path.glob("*.npz"))
            if len(npz) != 1:
                raise ArtifactError(
                    f"dataset: folder {path} must hold exactly one .npz dataset, found "
                    f"{len(npz)}; give the file"
                )
            path = npz[0]
        return path, r
    run = get_run(r.value, uri)
    stem = _dataset_files(run, uri)
    npz = download(r.value, f"{stem}.npz", cache_dir, uri)
    download(r.value, f"{stem}.json", cache_dir, uri)
    return npz, r


def dataset_checksum(ref: str, cache_dir: str | Path, uri: str | None = None) -> str:
    """The SHA-256 recorded in the dataset's metadata (cheap: no array is read)."""
    from rodexp.plugins.backends.sim.dataset import DatasetError, load_dataset

    npz, _ = dataset_path(ref, cache_dir, uri)
    json_path = npz.with_suffix(".json")
    try:
        return str(json.loads(json_path.read_text())["sha256"])
    except (OSError, KeyError, json.JSONDecodeError):
        load_dataset(npz)  # raises the precise DatasetError
        raise DatasetError(f"{json_path}: no sha256 in the metadata") from None


def load_dataset_ref(ref: str, cache_dir: str | Path,
                     uri: str | None = None) -> tuple[Any, Any, dict, DatasetInfo]:
    """Load and verify (checksum) the dataset ``ref``. Returns ``(C, R, meta, info)``."""
    from rodexp.plugins.backends.sim.dataset import load_dataset

    npz, r = dataset_path(ref, cache_dir, uri)
    C, R, meta = load_dataset(npz, verify=True)
    info = DatasetInfo(
        source=r.kind, ref=r.text, path=str(npz), sha256=str(meta["sha256"]),
        n_samples=int(C.shape[0]), n_points=int(C.shape[1]), run_id=r.run_id,
    )
    return C, R, meta, info


# -- trained models ------------------------------------------------------------------------


def read_model_dir(folder: str | Path) -> tuple[Path, dict]:
    """``(model file, meta)`` of a ``model/`` folder written by train_features."""
    folder = Path(folder)
    meta_path = folder / MODEL_META
    if not meta_path.is_file():
        raise ArtifactError(f"{folder}: no {MODEL_META}: not a model folder of train_features")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise ArtifactError(f"{meta_path}: not valid JSON ({exc})") from None
    if meta.get("format") != MODEL_FORMAT:
        raise ArtifactError(f"{meta_path}: format {meta.get('format')!r} is not {MODEL_FORMAT!r}")
    if meta.get("version") != MODEL_FORMAT_VERSION:
        raise ArtifactError(
            f"{meta_path}: version {meta.get('version')!r} is not supported (this code reads "
            f"version {MODEL_FORMAT_VERSION})"
        )
    model_file = folder / str(meta.get("model_file", ""))
    if not model_file.is_file():
        raise ArtifactError(f"{meta_path}: its model file {model_file.name!r} is missing")
    return model_file, meta


def model_path(ref: str, cache_dir: str | Path,
               uri: str | None = None) -> tuple[Path, dict, Reference]:
    """Local model file for ``ref`` (a file, a model/ folder or a train_features run) and the
    folder's meta.json (``{}`` for a bare file)."""
    r = parse_reference(ref, "model")
    if r.kind == "path":
        path = Path(r.value)
        if path.is_dir():
            file, meta = read_model_dir(path)
            return file, meta, r
        return path, {}, r
    run = get_run(r.value, uri)
    names = {a.path for a in list_artifacts(r.value, MODEL_DIR, uri)}
    if f"{MODEL_DIR}/{MODEL_META}" not in names:
        raise ArtifactError(
            f"MLflow run {r.value} has no artifact {MODEL_DIR}/: is it a train_features run? "
            f"(its task: {_task_of(run)})"
        )
    folder = download(r.value, MODEL_DIR, cache_dir, uri)
    file, meta = read_model_dir(folder)
    return file, meta, r


def load_model_ref(ref: str, cache_dir: str | Path, uri: str | None = None) -> tuple[Any, dict]:
    """Load a trained features model (never unpickles). Returns ``(features, info)`` with
    ``info`` = ``{"source": path | run, "ref", "run_id", "path", "meta"}``."""
    from rodexp.plugins.features.serialization import load_features

    file, meta, r = model_path(ref, cache_dir, uri)
    features = load_features(file)
    return features, {"source": r.kind, "ref": r.text, "run_id": r.run_id, "path": str(file),
                      "meta": meta}
