"""The tracking store: where runs go, the start-up check, the client, the experiment.

The tracking URI is ``MLFLOW_TRACKING_URI`` if set, else a SQLite database
``<outputs>/mlflow.db`` (artifacts under ``<outputs>/mlartifacts``). :func:`check_store` fails
within a few seconds, naming the URI, when the store cannot be used; on a store that has no
schema yet it prints one line saying that MLflow is creating it (the first run on a new store
takes several seconds more: MLflow's own schema migrations), unless it could make the new store
a copy of a template of MLflow's schema (:mod:`rodexp.tracking.template`, built by
``scripts/install``).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from rodexp.interfaces import RodexpError

PARENT_FILE = "mlflow_parent.json"
RUN_FILE = "mlflow_run.json"  # run id, experiment id and tracking URI of a run folder's run
PENDING_FILE = "mlflow_pending.jsonl"  # what MLflow did not receive (rodexp --recover sends it)
#: how to create a run that the MLflow helper process creates later (rodexp --recover reads it)
CREATE_FILE = "mlflow_create.json"
CONFIG_ERROR_FILE = "config_error.txt"  # a sweep job that stopped at a config error
TAG_SWEEP = "rodexp.sweep_dir"
TAG_JOB = "rodexp.job_num"
TAG_OVERRIDES = "rodexp.overrides"
TAG_TASK = "rodexp.task"
TAG_KIND = "rodexp.run_kind"
TAG_SWEEP_ID = "rodexp.sweep_id"

#: MLflow's HTTP settings rodexp uses unless they are set in the environment: one request
#: gives up after about 3 attempts x 20 s (a dead server: about 3 s), not after 4 minutes
HTTP_DEFAULTS = {
    "MLFLOW_HTTP_REQUEST_TIMEOUT": "20",
    "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "2",
    "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1",
    "MLFLOW_HTTP_REQUEST_BACKOFF_JITTER": "0.5",
}
CHECK_TIMEOUT_S = 3.0  # the start-up check of the store (HTTP /health, SQLite write lock)


class TrackingStoreError(RodexpError):
    """The MLflow tracking store cannot be used (unreachable, not writable, not a store)."""


def bound_http_retries() -> None:
    """Set :data:`HTTP_DEFAULTS` in the environment where the user has not set them."""
    for key, value in HTTP_DEFAULTS.items():
        os.environ.setdefault(key, value)


def output_root(cfg: Any = None) -> Path:
    """The project's outputs/ folder, absolute (config ``paths.output_root``)."""
    root = None
    if cfg is not None:
        try:
            root = cfg.paths.output_root
        except Exception:  # noqa: BLE001 - config without paths
            root = None
    if root is None:
        root = os.environ.get("RODEXP_OUTPUT_DIR", "outputs")
    return Path(str(root)).expanduser().resolve()


def tracking_uri(root: Path | None = None) -> str:
    """``MLFLOW_TRACKING_URI`` if set, else ``sqlite:////<outputs>/mlflow.db``."""
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env:
        return env
    root = Path(root) if root is not None else output_root()
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError:
        pass  # check_store names the problem
    return "sqlite:///" + str((root / "mlflow.db").resolve())


def open_client(uri: str):
    from mlflow.tracking import MlflowClient

    bound_http_retries()
    return MlflowClient(tracking_uri=uri)


def sqlite_path(uri: str) -> str | None:
    """The database file of a ``sqlite:///`` URI (None for other URIs or ``:memory:``)."""
    if not uri.startswith("sqlite:"):
        return None
    path = uri[len("sqlite:"):]
    path = path[3:] if path.startswith("///") else path.lstrip("/")
    path = path.split("?", 1)[0]
    return None if path in ("", ":memory:") else path


def check_store(uri: str, timeout_s: float = CHECK_TIMEOUT_S) -> bool:
    """Fail fast (TrackingStoreError naming ``uri``) when the tracking store cannot be used;
    return True for a SQLite store that has no MLflow schema yet (MLflow creates it next).

    * ``http(s)://``: ``GET <uri>/health`` must get an answer within ``timeout_s`` (any HTTP
      status counts as an answer: a proxy or another server layout is not second-guessed);
    * ``sqlite:///``: the database's folder must exist or be creatable, and the database must
      take a write lock within ``timeout_s`` (a read-only file or folder, a file that is not a
      database, a path through a regular file all fail here, not after minutes in MLflow);
      a database that does not exist yet is first made a copy of MLflow's empty schema when
      a template of it was built (:mod:`rodexp.tracking.template`: milliseconds instead of
      MLflow's migrations), and is then not new;
    * other stores (``file:``, ``postgresql://``, ``databricks``): not checked.
    """
    hint = ("set MLFLOW_TRACKING_URI to a store you can reach and write, or unset it for the "
            "local SQLite store under outputs/")
    if uri.startswith(("http://", "https://")):
        import urllib.error
        import urllib.request

        url = uri.rstrip("/") + "/health"
        try:
            with urllib.request.urlopen(url, timeout=timeout_s):  # noqa: S310 - the user's URI
                return False
        except urllib.error.HTTPError:
            return False  # it answered
        except (OSError, ValueError) as exc:
            reason = getattr(exc, "reason", exc)
            raise TrackingStoreError(
                f"MLflow tracking server {uri} does not answer ({url}: {reason}): is it "
                f"running? Or {hint}") from None
    path = sqlite_path(uri)
    if path is None:
        return False
    db = Path(path)
    import sqlite3

    blocker = next((p for p in [db.parent, *db.parent.parents] if p.exists()), None)
    if blocker is not None and not blocker.is_dir():
        where = (f"the database's folder {blocker} is a file" if blocker == db.parent else
                 f"{blocker} is a file, so the database's folder {db.parent} cannot be made")
        raise TrackingStoreError(f"MLflow tracking store {uri}: {where}; {hint}")
    try:
        db.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TrackingStoreError(
            f"MLflow tracking store {uri}: cannot create its folder {db.parent} "
            f"({exc.strerror or exc}); {hint}") from None
    if db.is_dir():
        raise TrackingStoreError(f"MLflow tracking store {uri}: {db} is a folder, not a "
                                 f"database file; {hint}")
    if not db.exists():  # a new store: a copy of MLflow's schema if one was built
        from rodexp.tracking.template import install

        install(db)
    try:
        con = sqlite3.connect(str(db), timeout=timeout_s)
        try:
            con.execute("BEGIN IMMEDIATE")  # needs write access to the file and its folder
            new = con.execute("SELECT count(*) FROM sqlite_master WHERE type = 'table' AND "
                              "name = 'alembic_version'").fetchone()[0] == 0
            con.execute("ROLLBACK")
        finally:
            con.close()
    except sqlite3.Error as exc:
        text = str(exc)
        why = {"readonly": "the database or its folder is read-only",
               "not a database": "the file is not an SQLite database",
               "locked": f"the database stayed locked for {timeout_s:g} s",
               "unable to open": "the database file cannot be opened or created"}
        reason = next((v for k, v in why.items() if k in text), text)
        raise TrackingStoreError(f"MLflow tracking store {uri} is not usable: {reason} "
                                 f"({text}); {hint}") from None
    return new


def announce_if_new(uri: str, new: bool) -> None:
    """One line when MLflow is about to create a store's schema (the first run on a new
    SQLite store takes several seconds longer: MLflow runs all its schema migrations)."""
    if new:
        print(f"[rodexp] creating the MLflow store {sqlite_path(uri)} (a new store: MLflow "
              "sets up its tables, a few seconds, once)", flush=True)


def retry(fn, *args, attempts: int = 8, **kwargs):
    """Call ``fn`` retrying on SQLite lock contention between parallel jobs."""
    delay = 0.05
    for i in range(attempts):
        try:
            return fn(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - filtered below
            text = str(exc).lower()
            transient = "locked" in text or "busy" in text or "unique constraint" in text
            if not transient or i == attempts - 1:
                raise
            time.sleep(delay)
            delay = min(delay * 2, 1.0)
    return None  # pragma: no cover


def get_or_create_experiment(client, name: str, root: Path, uri: str) -> str:
    exp = client.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    artifact_location = None
    if uri.startswith("sqlite:") or uri.startswith("file:") or "://" not in uri:
        artifact_location = (root / "mlartifacts" / name).resolve().as_uri()
    try:
        return client.create_experiment(name, artifact_location=artifact_location)
    except Exception:  # noqa: BLE001 - created meanwhile by a parallel job
        time.sleep(0.1)
        exp = client.get_experiment_by_name(name)
        if exp is None:
            raise
        return exp.experiment_id



def experiment_name(cfg: Any) -> str:
    try:
        return str(cfg.task.name)
    except Exception:  # noqa: BLE001
        return "rodexp"



def ui_address(uri: str, experiment_id: str | None, run_id: str | None = None) -> str:
    """Where to look at a run: ``mlflow ui ...`` and the page that opens on the runs table."""
    page = f"#/experiments/{experiment_id}/runs" + (f"/{run_id}" if run_id else "") \
        if experiment_id else ""
    if uri.startswith("sqlite:"):
        return f"mlflow ui --backend-store-uri {uri}, then http://127.0.0.1:5000/{page}"
    if uri.startswith(("http://", "https://")):
        return uri.rstrip("/") + "/" + page
    return uri


