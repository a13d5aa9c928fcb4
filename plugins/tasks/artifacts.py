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
:func:`rodexp.data.load_dataset` (format, shapes, SHA-256) every time
they are loaded; models are opened with
:func:`rodexp.plugins.features.serialization.load_features`, which never unpickles.

Errors say what was wrong: ``MLflow run 1234 has no artifact model/: is it a train_features
run?``.

Integrity
---------
Every features model file carries the SHA-256 of its content and is verified when it is
loaded (:mod:`rodexp.plugins.features.serialization`). A *folder* (a features cache entry
``outputs/cache/features/<key>/``) is sealed with :func:`write_checked`, which writes a
``SHA256SUMS`` manifest of every file in it (the format of ``sha256sum``, so
``sha256sum -c SHA256SUMS`` checks it by hand too), and checked with :func:`verify`.
:func:`verify_or_discard` is what a cache reader calls: a bad entry (a file changed, missing
or added, or no manifest) is reported with a warning and moved out of the way, so it is
refitted instead of being used.

Models and data of the wrong size or kind
-----------------------------------------
:func:`load_model_for_run` loads ``task.fit.model`` for a run and checks it against the run:
the number of centerline points N the run's backend (or camera extractor) delivers, and every
``features`` value the user set on the command line. A contradiction is refused (the model's
own config is what would run); otherwise the model's real config is logged as the run's
``features.*`` params and printed. :func:`dataset_checksum` with ``expected`` checks a
dataset's N and units the same way, before any array is read.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import sys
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
    """A reference that names no readable file and no suitable MLflow run, or a model or
    dataset that does not fit the run."""


class IntegrityError(ArtifactError):
    """A sealed folder whose files do not match its ``SHA256SUMS`` manifest."""


MANIFEST = "SHA256SUMS"


def file_sha256(path: str | Path, chunk: int = 1 << 20) -> str:
    """SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def _files(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")
                  if p.is_file() and p.name != MANIFEST)


def write_checked(folder: str | Path) -> Path:
    """Seal ``folder``: write ``<folder>/SHA256SUMS`` with the SHA-256 of every file in it
    (recursively; lines ``<hex>  <relative path>``, as ``sha256sum`` writes them). Call it
    after the last file is written and before the folder is published. Returns the manifest."""
    folder = Path(folder)
    lines = [f"{file_sha256(folder / rel)}  {rel}\n" for rel in _files(folder)]
    path = folder / MANIFEST
    path.write_text("".join(lines))
    return path


def verify(folder: str | Path, what: str = "folder") -> None:
    """Check ``folder`` against its ``SHA256SUMS``; IntegrityError naming every file that
    changed, is missing or is not in the manifest (and a folder without a manifest)."""
    folder = Path(folder)
    manifest = folder / MANIFEST
    if not manifest.is_file():
        raise IntegrityError(
            f"{what} {folder}: no {MANIFEST} manifest (written by an older rodexp, or "
            "interrupted), so its files cannot be verified")
    recorded: dict[str, str] = {}
    for n, line in enumerate(manifest.read_text().splitlines(), 1):
        digest, sep, rel = line.partition("  ")
        if not sep or len(digest) != 64:
            raise IntegrityError(f"{manifest}: line {n} is not '<sha256>  <file>': {line!r}")
        recorded[rel] = digest
    problems = []
    for rel, digest in recorded.items():
        path = folder / rel
        if not path.is_file():
            problems.append(f"{rel} is missing")
        elif file_sha256(path) != digest:
            problems.append(f"{rel} changed (SHA-256 differs from the manifest)")
    problems += [f"{rel} is not in the manifest" for rel in _files(folder) if rel not in recorded]
    if problems:
        raise IntegrityError(f"{what} {folder}: " + "; ".join(problems))


def verify_or_discard(folder: str | Path, what: str = "features cache entry") -> bool:
    """True if ``folder`` matches its manifest. Otherwise print a warning saying why, move the
    folder out of the way (renamed, then deleted: a parallel reader never sees half of it) and
    return False, so that the caller rebuilds it."""
    folder = Path(folder)
    try:
        verify(folder, what)
        return True
    except IntegrityError as exc:
        print(f"[rodexp] warning: {exc}; discarding it and fitting again", file=sys.stderr,
              flush=True)
    aside = folder.with_name(f".bad-{folder.name}-{os.getpid()}")
    try:
        os.rename(folder, aside)
    except OSError:
        return False  # removed meanwhile (a parallel job discarded it first)
    shutil.rmtree(aside, ignore_errors=True)
    return False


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
    import mlflow.artifacts

    from rodexp import tracking

    uri = uri or tracking.tracking_uri()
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
            local = Path(mlflow.artifacts.download_artifacts(
                run_id=run_id, artifact_path=artifact_path, dst_path=str(tmp), tracking_uri=uri))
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


def dataset_checksum(ref: str, cache_dir: str | Path, uri: str | None = None,
                     expected: Expected | None = None) -> str:
    """The SHA-256 recorded in the dataset's metadata (cheap: no array is read). With
    ``expected`` (:func:`expected_centerlines`), a dataset of another N or other units than
    the run's centerlines is refused here, naming both."""
    from rodexp.data import DatasetError, load_dataset

    npz, _ = dataset_path(ref, cache_dir, uri)
    json_path = npz.with_suffix(".json")
    try:
        meta = json.loads(json_path.read_text())
        digest = str(meta["sha256"])
    except (OSError, KeyError, TypeError, json.JSONDecodeError):
        load_dataset(npz)  # raises the precise DatasetError
        raise DatasetError(f"{json_path}: no sha256 in the metadata") from None
    if expected is not None:
        check_dataset_fits(meta, expected, npz)
    return digest


@dataclass(frozen=True)
class Expected:
    """What a run's centerlines are: ``n_points`` N (None: unknown), the config key that sets
    it, and their ``units`` (``m`` in the direct path, ``px`` through a camera)."""

    n_points: int | None
    key: str
    units: str


def observes_images(cfg: Any) -> bool:
    """True when the run's centerlines come from camera frames through the ``centerline``
    extractor (``backend.observation=image``, or a backend that only sees through a camera,
    such as ``ur5``) -- the rule of :func:`rodexp.plugins.tasks.common.observation_extractor`."""
    from rodexp import registry

    backend = cfg.get("backend") or {}
    if backend.get("observation", "centerline") == "image":
        return True
    name = backend.get("name")
    try:
        return bool(name and getattr(registry.get_class("backend", name), "observes_images",
                                     False))
    except registry.RegistryError:
        return False


def expected_centerlines(cfg: Any) -> Expected:
    """N and units of the centerlines this run's loop will encode (see :class:`Expected`)."""
    if observes_images(cfg):
        node, key, units = cfg.get("centerline") or {}, "centerline.n_points", "px"
    else:
        node, key, units = cfg.get("backend") or {}, "backend.n_points", "m"
    n = node.get("n_points") if hasattr(node, "get") else None
    return Expected(int(n) if n is not None else None, key, units)


def check_dataset_fits(meta: dict, expected: Expected, path: Any) -> None:
    """Refuse a dataset whose N or centerline units differ from the run's (DatasetError)."""
    from rodexp.data import DatasetError

    n = meta.get("n_points")
    if expected.n_points is not None and n is not None and int(n) != expected.n_points:
        raise DatasetError(
            f"{path}: the dataset's centerlines have N = {n} points, but this run's "
            f"centerlines have N = {expected.n_points} ({expected.key}); use a dataset made "
            f"with {expected.key}={expected.n_points}, or set {expected.key}={n}")
    units = (meta.get("units") or {}).get("C") or meta.get("centerline_units")
    if units is not None and units != expected.units:
        where = "camera frames (pixels)" if expected.units == "px" else "the simulator (metres)"
        raise DatasetError(
            f"{path}: the dataset's centerlines are in {units}, but this run's come from "
            f"{where}, in {expected.units}: a model fitted on them would encode the wrong "
            "coordinates")


def load_dataset_ref(ref: str, cache_dir: str | Path,
                     uri: str | None = None) -> tuple[Any, Any, dict, DatasetInfo]:
    """Load and verify (checksum) the dataset ``ref``. Returns ``(C, R, meta, info)``."""
    from rodexp.data import load_dataset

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
    if (folder / MANIFEST).is_file():  # a sealed folder: every file checked, meta.json too
        verify(folder, "model folder")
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


def _explicit_features_overrides(overrides: list[str]) -> list[str]:
    """Config keys under ``features`` set on the command line: ``features`` (the group
    choice) and ``features.K`` (a value), without the ``+`` / ``++`` / ``~`` prefixes."""
    keys = []
    for text in overrides or []:
        key = str(text).split("=", 1)[0].lstrip("+~").strip()
        if key == "features" or key.startswith("features."):
            keys.append(key)
    return keys


def load_model_for_run(ctx: Any, ref: str, uri: str | None = None) -> tuple[Any, dict]:
    """``task.fit.model`` for the run of ``ctx``: load it (checksum verified), check that it
    fits the run, log and print its real config. Returns ``(features, info)`` as
    :func:`load_model_ref`.

    * N: the model's number of centerline points must be the run's
      (:func:`expected_centerlines`), else ArtifactError naming both;
    * the ``features`` group: a loaded model is used as it was trained, so a value the user
      set on the command line (``features=pca``, ``features.p=2``) that differs from the
      model's is refused (ArtifactError saying which). Values the user did not set (the group's
      defaults) do not count: the model wins, and this is printed;
    * the model's plugin name and config are logged as the run's ``features.*`` params (the
      tracker leaves those out at the start of a run that names a model) and the run is
      tagged ``rodexp.features_config = model``.
    """
    import dataclasses

    features, info = load_model_ref(ref, ctx.cache_dir, uri)
    name = str(getattr(features, "plugin_name", None) or info["meta"].get("plugin", "?"))
    model_cfg = dataclasses.asdict(features.cfg) if dataclasses.is_dataclass(features.cfg) \
        else dict(getattr(features.cfg, "__dict__", {}))
    where = f"task.fit.model={ref} ({info['path']})"
    exp = expected_centerlines(ctx.cfg)
    n_model = getattr(features, "n_points_", None)
    if exp.n_points is not None and n_model is not None and int(n_model) != exp.n_points:
        raise ArtifactError(
            f"{where}: the model was fitted on centerlines of N = {n_model} points, but this "
            f"run's centerlines have N = {exp.n_points} ({exp.key}); use a model trained with "
            f"{exp.key}={exp.n_points}, or set {exp.key}={n_model}")
    group = ctx.cfg.get("features") or {}
    clashes = []
    for key in _explicit_features_overrides(getattr(ctx, "overrides", [])):
        if key == "features":
            if group.get("name") != name:
                clashes.append(f"features={group.get('name')} (the model is {name})")
            continue
        sub = key.split(".", 1)[1].split(".")[0]
        wanted = group.get(sub)
        if sub == "name":
            if wanted != name:
                clashes.append(f"features.name={wanted} (the model is {name})")
        elif sub not in model_cfg:
            clashes.append(f"features.{sub}={wanted} (a {name} model has no {sub!r})")
        elif _plain_value(wanted) != _plain_value(model_cfg[sub]):
            clashes.append(f"features.{sub}={_plain_value(wanted)} (the model has "
                           f"{sub} = {_plain_value(model_cfg[sub])})")
    if clashes:
        raise ArtifactError(
            f"{where} is a {name} model with p = {features.p}, trained with its own config, "
            f"but this run sets {'; '.join(clashes)}. A loaded model runs as it was trained: "
            "drop those features overrides, or train a model with them "
            f"(rodexp task=train_features features={name} ...)")
    params = {"features.name": name}
    params.update({f"features.{k}": (json.dumps(v) if isinstance(v, (list, dict)) else str(v))
                   for k, v in model_cfg.items()})
    tracker = getattr(ctx, "tracker", None)
    if tracker is not None:
        tracker.log_params(params)
        tracker.set_tags({"rodexp.features_config": "model", "rodexp.features_model": ref})
    print(f"[rodexp] features: using the model {ref} as it was trained: {name}, p = "
          f"{features.p}, N = {n_model}; its config, not the features group, is logged as "
          "the features.* params", flush=True)
    return features, info


def _plain_value(v: Any) -> Any:
    from rodexp import registry

    v = registry._plain(v)
    return list(v) if isinstance(v, tuple) else v


def load_model_ref(ref: str, cache_dir: str | Path, uri: str | None = None) -> tuple[Any, dict]:
    """Load a trained features model (never unpickles). Returns ``(features, info)`` with
    ``info`` = ``{"source": path | run, "ref", "run_id", "path", "meta"}``."""
    from rodexp.plugins.features.serialization import load_features

    file, meta, r = model_path(ref, cache_dir, uri)
    features = load_features(file)
    return features, {"source": r.kind, "ref": r.text, "run_id": r.run_id, "path": str(file),
                      "meta": meta}
