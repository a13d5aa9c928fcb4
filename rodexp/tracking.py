"""MLflow tracking: runs, sweep grouping, params, per-step metrics, artifacts.

Where runs go
-------------
The tracking URI is ``MLFLOW_TRACKING_URI`` if set, else the embedded default: a SQLite
database ``<outputs>/mlflow.db`` created on first use, with artifacts under
``<outputs>/mlartifacts``. Browse it with::

    mlflow ui --backend-store-uri sqlite:///$PWD/outputs/mlflow.db

and open ``http://127.0.0.1:5000/#/experiments/<id>/runs`` (the runs table; MLflow 3 opens an
experiment on its GenAI overview otherwise). :func:`start_run` prints that address.

One MLflow experiment per task (``deform``, ``generate``, ...). A run's params are the
resolved config flattened to dotted keys (``estimator.name``, ``controller.H``); the resolved
config (``config.yaml``), Hydra's ``.hydra/`` folder and the environment (``environment/``:
package versions as a pip constraints file, BLAS kernel; :mod:`rodexp.environment`) are
artifacts. A stand-alone run is named by its task and command-line overrides
(``deform estimator=bfgs controller.H=8``), a sweep job by ``<task> #<job> <overrides>``.
When ``task.fit.model`` names a trained model, the ``features.*`` params are the model's own
config (logged once it is loaded), not the ``features`` group's.

The loop never waits on the network
-----------------------------------
Every record goes to the run folder first: per-step metrics are appended to ``metrics.jsonl``
as they happen (flushed each line, so a killed process keeps every completed step), artifacts
are written there before they are sent. MLflow gets everything from ONE background thread
(:class:`_Uploader`) that sends the queued records in order: metrics in batches (at most every
``flush_every_s`` seconds or ``flush_every_n`` values), params, tags, artifacts, and at the end
the run's status. A record leaves the queue only once MLflow has it. When the store does not
answer, the thread backs off (1, 2, 4 ... 30 s) and tries again, while the loop runs on at
full speed; each attempt is bounded by MLflow's own HTTP settings, which rodexp sets unless
you did (``MLFLOW_HTTP_REQUEST_TIMEOUT`` = 20 s, ``MLFLOW_HTTP_REQUEST_MAX_RETRIES`` = 2,
``MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR`` = 1; MLflow's defaults retry for about 4 minutes).
A record the store refuses outright (a bad value) is dropped with a warning.

At the end, :meth:`Tracker.terminate` waits for the queue while the store keeps accepting
records, at most ``final_flush_s`` (5 s) once it stops answering, and at most
``interrupt_flush_s`` (1 s) after Ctrl-C, so a SIGINT ends a run within about 2 s. Whatever
was not delivered is listed in ``<run dir>/mlflow_pending.jsonl`` (params, tags, artifacts,
the final status; the metrics are in ``metrics.jsonl``) and the command says so:
``rodexp --recover RUN_DIR`` sends it all once the store is back (:mod:`rodexp.recovery`).

At the start, :func:`check_store` fails within a few seconds, with a message that names the
URI, when the store cannot be used: an HTTP server that does not answer (``/health``), a
SQLite database or folder that cannot be written, a file that is not a database.

A run that raises is marked FAILED with its traceback as an artifact, and keeps what it
logged; an interrupted run (SIGINT, SIGTERM) is marked KILLED. A run that logs nothing for a
while prints a progress line every ``RODEXP_PROGRESS_S`` seconds (default 30; 0: never):
its step and T3, or, before the first step, where it is (``fitted_features >
random_motion_centerlines > SimBackend.reset``).

Sweeps
------
``rodexp -m ...`` groups its jobs under one parent run. The parent is created once, in the
launching process, by the Hydra callback :class:`SweepCallback` before any job starts, and
its id is written to ``<sweep dir>/mlflow_parent.json``; every job (also in the joblib
launcher's worker processes) reads it, so there is no race and no collision.

Every job's run is tagged ``rodexp.sweep_id`` (the parent's run id: unique per launch, also
when a sweep is rerun into the same ``hydra.sweep.dir``), ``rodexp.sweep_dir``,
``rodexp.job_num`` and ``rodexp.overrides``. A job that raises is marked FAILED and the other
jobs go on (:func:`rodexp.cli.run`); at the end the parent is FINISHED, or FAILED with the
number of failed jobs in its tag ``rodexp.n_failed`` (also if the sweep itself dies: an
``atexit`` hook closes a parent that was left open, within a few seconds). A sweep killed
with SIGKILL leaves its parent RUNNING: ``rodexp --recover SWEEP_DIR`` recovers every job and
closes the parent.
"""

from __future__ import annotations

import atexit
import collections
import json
import math
import os
import sys
import threading
import time
import traceback
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from rodexp.interfaces import RodexpError

PARENT_FILE = "mlflow_parent.json"
RUN_FILE = "mlflow_run.json"  # run id, experiment id and tracking URI of a run folder's run
PENDING_FILE = "mlflow_pending.jsonl"  # what MLflow did not receive (rodexp --recover sends it)
CONFIG_ERROR_FILE = "config_error.txt"  # a sweep job that stopped at a config error
MAX_PARAM_VALUE = 6000  # MLflow's limit on a param value's length (characters)
MAX_PARAM_KEY = 250
MAX_BATCH_PARAMS = 100
MAX_BATCH_METRICS = 1000
TAG_SWEEP = "rodexp.sweep_dir"
TAG_JOB = "rodexp.job_num"
TAG_OVERRIDES = "rodexp.overrides"
TAG_TASK = "rodexp.task"
TAG_KIND = "rodexp.run_kind"
TAG_SWEEP_ID = "rodexp.sweep_id"
# the outcome of the last multirun of this process (read by rodexp.cli.main for the exit code)
LAST_SWEEP: dict[str, Any] = {}
# sweep parents opened by this process and not closed yet: (tracking URI, run id)
OPEN_PARENTS: list[tuple[str, str]] = []

#: MLflow's HTTP settings rodexp uses unless they are set in the environment: one request
#: gives up after about 3 attempts x 20 s (a dead server: about 3 s), not after 4 minutes
HTTP_DEFAULTS = {
    "MLFLOW_HTTP_REQUEST_TIMEOUT": "20",
    "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "2",
    "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1",
    "MLFLOW_HTTP_REQUEST_BACKOFF_JITTER": "0.5",
}
CHECK_TIMEOUT_S = 3.0  # the start-up check of the store (HTTP /health, SQLite write lock)
FINAL_FLUSH_S = 5.0  # terminate: how long to keep trying once the store stopped answering
INTERRUPT_FLUSH_S = 1.0  # terminate after Ctrl-C / SIGTERM: at most this long
MAX_BACKOFF_S = 30.0  # the uploader's longest wait between two attempts
# MLflow error codes that mean "this record is refused", not "the store is away"
_PERMANENT_CODES = {"INVALID_PARAMETER_VALUE", "RESOURCE_DOES_NOT_EXIST",
                    "RESOURCE_ALREADY_EXISTS", "BAD_REQUEST", "INVALID_STATE",
                    "PERMISSION_DENIED", "UNAUTHENTICATED"}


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


def _client(uri: str):
    from mlflow.tracking import MlflowClient

    bound_http_retries()
    return MlflowClient(tracking_uri=uri)


def _sqlite_path(uri: str) -> str | None:
    """The database file of a ``sqlite:///`` URI (None for other URIs or ``:memory:``)."""
    if not uri.startswith("sqlite:"):
        return None
    path = uri[len("sqlite:"):]
    path = path[3:] if path.startswith("///") else path.lstrip("/")
    path = path.split("?", 1)[0]
    return None if path in ("", ":memory:") else path


def check_store(uri: str, timeout_s: float = CHECK_TIMEOUT_S) -> None:
    """Fail fast (TrackingStoreError naming ``uri``) when the tracking store cannot be used.

    * ``http(s)://``: ``GET <uri>/health`` must get an answer within ``timeout_s`` (any HTTP
      status counts as an answer: a proxy or another server layout is not second-guessed);
    * ``sqlite:///``: the database's folder must exist or be creatable, and the database must
      take a write lock within ``timeout_s`` (a read-only file or folder, a file that is not a
      database, a path through a regular file all fail here, not after minutes in MLflow);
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
                return
        except urllib.error.HTTPError:
            return  # it answered
        except (OSError, ValueError) as exc:
            reason = getattr(exc, "reason", exc)
            raise TrackingStoreError(
                f"MLflow tracking server {uri} does not answer ({url}: {reason}): is it "
                f"running? Or {hint}") from None
    path = _sqlite_path(uri)
    if path is None:
        return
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
    try:
        con = sqlite3.connect(str(db), timeout=timeout_s)
        try:
            con.execute("BEGIN IMMEDIATE")  # needs write access to the file and its folder
            con.execute("SELECT count(*) FROM sqlite_master").fetchone()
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


def _retry(fn, *args, attempts: int = 8, **kwargs):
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


def flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Flatten nested mappings/lists to dotted keys: {"a": {"b": 1}} -> {"a.b": 1}."""
    out: dict[str, Any] = {}
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            key = f"{prefix}.{k}" if prefix else str(k)
            if isinstance(v, Mapping) and v:
                out.update(flatten(v, key))
            else:
                out[key] = v
    else:
        out[prefix] = obj
    return out


def params_from_config(cfg: Any) -> dict[str, str]:
    """Resolved config -> MLflow params (dotted keys, values within MLflow's limits)."""
    from omegaconf import DictConfig, OmegaConf

    container = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
    params = {}
    for key, value in flatten(container).items():
        text = json.dumps(value) if isinstance(value, (list, dict)) else str(value)
        if len(text) > MAX_PARAM_VALUE:
            text = text[: MAX_PARAM_VALUE - 20] + "...[truncated]"
        params[key[:MAX_PARAM_KEY]] = text
    return params


def _finite(value: Any) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _permanent(exc: BaseException) -> bool:
    """True when the store refused the record itself (retrying cannot help)."""
    if isinstance(exc, (FileNotFoundError, IsADirectoryError, TypeError, ValueError)) and \
            not hasattr(exc, "error_code"):
        return True
    return getattr(exc, "error_code", None) in _PERMANENT_CODES


class _Uploader:
    """The one thread that sends a run's records to MLflow, in order (module docstring).

    Records are tuples: ``("metric", Metric)``, ``("params", [Param])``, ``("tags",
    [RunTag])``, ``("artifact", local path, artifact path or None)``, ``("terminate",
    status)``. Consecutive metrics are sent as one ``log_batch``.
    """

    def __init__(self, client: Any, uri: str, run_id: str, flush_every_s: float,
                 flush_every_n: int) -> None:
        self.client, self.uri, self.run_id = client, uri, run_id
        self.flush_every_s, self.flush_every_n = flush_every_s, flush_every_n
        self._queue: collections.deque = collections.deque()
        self._inflight: list = []
        self._cv = threading.Condition()
        self._n_metrics = 0
        self._urgent = False  # send now (a full batch, a non-metric record)
        self._wakeup = False  # send now even if the store did not answer last time
        self._stop = False
        self._last_send = time.monotonic()
        self.down_since: float | None = None  # set while the store does not answer
        self.last_error = ""
        self.n_sent = 0
        self.n_dropped = 0
        self._failures = 0  # consecutive failures of the record at the head of the queue
        self._thread = threading.Thread(target=self._run, name=f"rodexp-mlflow-{run_id[:8]}",
                                        daemon=True)
        self._thread.start()

    # -- the caller's side (never blocks on the network) ----------------------------------
    def put(self, records: list, urgent: bool = False) -> None:
        if not records:
            return
        with self._cv:
            was_empty = not self._queue
            self._queue.extend(records)
            self._n_metrics += sum(r[0] == "metric" for r in records)
            if urgent or self._n_metrics >= self.flush_every_n or any(
                    r[0] != "metric" for r in records):
                self._urgent = True
                self._wakeup = self._wakeup or urgent  # only this cuts a backoff short
                self._cv.notify()
            elif was_empty:
                self._cv.notify()  # start the flush_every_s clock

    @property
    def stopped(self) -> bool:
        return self._stop

    def backlog(self) -> int:
        with self._cv:
            return len(self._queue) + len(self._inflight)

    def idle(self) -> bool:
        with self._cv:
            return not self._queue and not self._inflight

    def wake(self) -> None:
        """Send now, also during a backoff (flush, terminate)."""
        with self._cv:
            self._urgent = self._wakeup = True
            self._cv.notify()

    def stop(self) -> list:
        """Stop sending; return what was not delivered (in order)."""
        with self._cv:
            self._stop = True
            self._cv.notify()
            return list(self._inflight) + list(self._queue)

    # -- the thread -----------------------------------------------------------------------
    def _run(self) -> None:
        backoff = 1.0
        while True:
            with self._cv:
                while not self._stop and not (self._queue and (
                        self._urgent
                        or time.monotonic() - self._last_send >= self.flush_every_s)):
                    self._cv.wait(timeout=self.flush_every_s if self._queue else None)
                if self._stop:
                    return
                self._urgent = self._wakeup = False
            if self._drain():
                backoff = 1.0
                continue
            with self._cv:  # the store did not answer: wait, but wake up for terminate
                if not self._stop and not self._wakeup:
                    self._cv.wait(timeout=backoff)
                self._urgent = self._wakeup = False
            backoff = min(2 * backoff, MAX_BACKOFF_S)

    def _take(self) -> list:
        with self._cv:
            if not self._queue:
                return []
            first = self._queue.popleft()
            batch = [first]
            if first[0] == "metric":
                while self._queue and self._queue[0][0] == "metric" and \
                        len(batch) < MAX_BATCH_METRICS:
                    batch.append(self._queue.popleft())
                self._n_metrics -= len(batch)
            self._inflight = batch
            return batch

    def _put_back(self, batch: list) -> None:
        with self._cv:
            self._queue.extendleft(reversed(batch))
            self._n_metrics += sum(r[0] == "metric" for r in batch)
            self._inflight = []

    def _send(self, batch: list) -> None:
        kind = batch[0][0]
        c = self.client
        if kind == "metric":
            _retry(c.log_batch, self.run_id, metrics=[r[1] for r in batch])
        elif kind == "params":
            _retry(c.log_batch, self.run_id, params=batch[0][1])
        elif kind == "tags":
            _retry(c.log_batch, self.run_id, tags=batch[0][1])
        elif kind == "artifact":
            local, artifact_path = batch[0][1], batch[0][2]
            if Path(local).is_dir():
                _retry(c.log_artifacts, self.run_id, str(local), artifact_path)
            else:
                _retry(c.log_artifact, self.run_id, str(local), artifact_path)
        elif kind == "terminate":
            _retry(c.set_terminated, self.run_id, batch[0][1])
        else:  # pragma: no cover - only the kinds above are queued
            raise ValueError(f"unknown record {kind!r}")

    def _drain(self) -> bool:
        """Send until the queue is empty; False when the store stopped answering."""
        while not self._stop:
            batch = self._take()
            if not batch:
                self._last_send = time.monotonic()
                return True
            try:
                self._send(batch)
            except Exception as exc:  # noqa: BLE001 - classified below
                self._failures += 1
                reachable = None
                if not _permanent(exc) and self._failures >= 5:
                    try:
                        check_store(self.uri)
                        reachable = True
                    except TrackingStoreError:
                        reachable = False
                if _permanent(exc) or reachable:
                    # refused (or failing again and again while the store answers): drop it
                    with self._cv:
                        self._inflight = []
                    self.n_dropped += len(batch)
                    print(f"[rodexp] warning: MLflow did not take a {batch[0][0]} record of "
                          f"run {self.run_id}: {type(exc).__name__}: "
                          f"{str(exc).splitlines()[0][:300] if str(exc) else ''}",
                          file=sys.stderr, flush=True)
                    self._failures = 0
                    continue
                self._put_back(batch)
                if self.down_since is None:
                    self.down_since = time.monotonic()
                    print(f"[rodexp] warning: the MLflow store {self.uri} does not answer "
                          f"({type(exc).__name__}: {str(exc).splitlines()[0][:200]}); the "
                          "run goes on, its records are kept in the run folder and sent when "
                          "the store is back", file=sys.stderr, flush=True)
                self.last_error = f"{type(exc).__name__}: {str(exc).splitlines()[0][:300]}"
                return False
            with self._cv:
                self._inflight = []
            self.n_sent += len(batch)
            self._failures = 0
            if self.down_since is not None:
                print(f"[rodexp] the MLflow store {self.uri} answers again", file=sys.stderr,
                      flush=True)
                self.down_since = None
        return True


def _where_main_thread_is() -> str:
    """``f > g > h``: the rodexp functions the main thread is in (innermost last)."""
    frame = sys._current_frames().get(threading.main_thread().ident)  # noqa: SLF001
    names: list[str] = []
    while frame is not None:
        mod = frame.f_globals.get("__name__", "")
        if mod.startswith("rodexp") and not mod.startswith(("rodexp.cli", "rodexp.tracking")):
            names.append(frame.f_code.co_qualname)
        frame = frame.f_back
    names.reverse()
    if len(names) > 6:  # the task's own steps and the innermost calls
        names = [*names[:2], "...", *names[-3:]]
    return " > ".join(names) if names else "?"


class Tracker:
    """One MLflow run plus its local record in the run folder (module docstring).

    Created by the CLI for every job; tasks see it through :class:`RunContext`. No method
    waits on the network except :meth:`flush` (on purpose) and :meth:`terminate` (bounded).
    """

    def __init__(
        self,
        uri: str,
        run_id: str,
        run_dir: Path,
        flush_every_s: float = 2.0,
        flush_every_n: int = 500,
        experiment_id: str | None = None,
        name: str = "",
    ) -> None:
        from mlflow.entities import Metric  # noqa: F401 - fail early if mlflow is broken

        self.uri = uri
        self.run_id = run_id
        self.experiment_id = experiment_id
        self.name = name
        self.run_dir = Path(run_dir)
        self.client = _client(uri)
        self.flush_every_s = flush_every_s
        self.flush_every_n = flush_every_n
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._jsonl = open(self.run_dir / "metrics.jsonl", "a", buffering=1)  # noqa: SIM115
        self._uploader = _Uploader(self.client, uri, run_id, flush_every_s, flush_every_n)
        self._t0 = time.monotonic()
        self._last_step: tuple[int, float | None] | None = None
        self._n_steps = 0
        self._done = threading.Event()
        every = float(os.environ.get("RODEXP_PROGRESS_S", "30") or 0)
        if every > 0:
            threading.Thread(target=self._progress, args=(every,), daemon=True,
                             name=f"rodexp-progress-{run_id[:8]}").start()

    # -- metrics -------------------------------------------------------------------------
    def log_metric(self, key: str, value: Any, step: int | None = None) -> None:
        self.log_metrics({key: value}, step=step)

    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None) -> None:
        """Append one line to ``metrics.jsonl`` (the record), then queue the values."""
        from mlflow.entities import Metric

        now_ms = int(time.time() * 1000)
        record: dict[str, Any] = {"t": now_ms / 1000.0}
        if step is not None:
            record["step"] = int(step)
        new = []
        for key, value in metrics.items():
            v = _finite(value)
            if v is None:
                record[key] = None if value is None else str(value)
                continue  # MLflow rejects NaN/inf in some stores: kept in the local file only
            record[key] = v
            new.append(("metric", Metric(key=key, value=v, timestamp=now_ms,
                                         step=int(step or 0))))
        self._jsonl.write(json.dumps(record) + "\n")
        self._uploader.put(new)
        if step is not None:
            self._n_steps += 1
            self._last_step = (int(step), record.get("T3") if "T3" in record else None)

    def flush(self, timeout_s: float | None = None) -> bool:
        """Wait until MLflow has every queued record: at most ``timeout_s``, and at most
        ``FINAL_FLUSH_S`` once the store stopped answering. True if it has them all."""
        up = self._uploader
        up.wake()
        t0 = time.monotonic()
        while not up.idle():
            now = time.monotonic()
            if timeout_s is not None and now - t0 >= timeout_s:
                return False
            if up.down_since is not None and now - max(t0, up.down_since) >= FINAL_FLUSH_S:
                return False
            time.sleep(0.01)
        return True

    # -- params, tags, artifacts ---------------------------------------------------------
    def log_params(self, params: Mapping[str, Any]) -> None:
        from mlflow.entities import Param

        items = [Param(str(k)[:MAX_PARAM_KEY], str(v)[:MAX_PARAM_VALUE]) for k, v in params.items()]
        self._uploader.put([("params", items[i : i + MAX_BATCH_PARAMS])
                            for i in range(0, len(items), MAX_BATCH_PARAMS)])

    def set_tag(self, key: str, value: Any) -> None:
        self.set_tags({key: value})

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        from mlflow.entities import RunTag

        self._uploader.put([("tags", [RunTag(k, str(v)[:5000]) for k, v in tags.items()])])

    def log_artifact(self, local_path: str | Path, artifact_path: str | None = None) -> None:
        """Queue a file or folder that exists on disk (do not change it afterwards)."""
        self._uploader.put([("artifact", str(Path(local_path).resolve()), artifact_path)])

    def log_dict(self, obj: Any, filename: str) -> Path:
        path = self.run_dir / filename
        path.parent.mkdir(parents=True, exist_ok=True)
        if filename.endswith((".yaml", ".yml")):
            import yaml

            path.write_text(yaml.safe_dump(obj, sort_keys=False))
        else:
            path.write_text(json.dumps(obj, indent=2, default=str))
        self.log_artifact(path, str(Path(filename).parent) if "/" in filename else None)
        return path

    def log_text(self, text: str, filename: str) -> Path:
        path = self.run_dir / filename
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        self.log_artifact(path, str(Path(filename).parent) if "/" in filename else None)
        return path

    def log_figure(self, fig: Any, filename: str) -> Path:
        path = self.run_dir / filename
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110, bbox_inches="tight")
        try:
            import matplotlib.pyplot as plt

            plt.close(fig)
        except Exception:  # noqa: BLE001
            pass
        self.log_artifact(path, str(Path(filename).parent) if "/" in filename else None)
        return path

    # -- progress ------------------------------------------------------------------------
    def _progress(self, every: float) -> None:
        last_seen = -1
        while not self._done.wait(every) and not self._uploader.stopped:
            elapsed = time.monotonic() - self._t0
            label = f"[rodexp] {self.name or 'run'}: {elapsed:.0f} s"
            where = _where_main_thread_is()
            where = f"; in {where}" if where != "?" else ""
            if self._last_step is None:
                text = f"{label}, no step logged yet{where}"
            elif self._n_steps == last_seen:
                text = f"{label}, step {self._last_step[0]} (no new step){where}"
            else:
                step, T3 = self._last_step
                rate = (self._n_steps - max(last_seen, 0)) / every
                text = f"{label}, step {step}" + (f", T3 = {T3:.4g}" if T3 is not None else "") \
                    + f" ({rate:.3g} steps/s)"
            last_seen = self._n_steps
            down = self._uploader.down_since
            if down is not None:
                text += f"; MLflow unreachable for {time.monotonic() - down:.0f} s"
            print(text, file=sys.stderr, flush=True)

    # -- end -----------------------------------------------------------------------------
    def terminate(self, status: str, final_flush_s: float = FINAL_FLUSH_S,
                  interrupt_flush_s: float = INTERRUPT_FLUSH_S) -> bool:
        """Close the local record, queue the final status and wait for MLflow: while it
        accepts records, or at most ``final_flush_s`` once it stopped answering, or at most
        ``interrupt_flush_s`` for a KILLED run (Ctrl-C again stops the wait). What it did not
        get is written to ``mlflow_pending.jsonl`` for ``rodexp --recover``. Returns True if
        MLflow has everything."""
        self._done.set()
        if not self._jsonl.closed:
            self._jsonl.close()
        up = self._uploader
        up.put([("terminate", status)], urgent=True)
        t0 = time.monotonic()
        told = False
        try:
            while not up.idle():
                now = time.monotonic()
                if not told and now - t0 >= 3.0 and status != "KILLED":
                    told = True
                    print(f"[rodexp] sending {up.backlog()} record(s) to MLflow at {self.uri} "
                          "(Ctrl-C leaves them for rodexp --recover)", file=sys.stderr,
                          flush=True)
                if status == "KILLED" and now - t0 >= interrupt_flush_s:
                    break
                if up.down_since is not None and now - max(t0, up.down_since) >= final_flush_s:
                    break
                time.sleep(0.01)
        except KeyboardInterrupt:
            pass
        left = up.stop()
        if not left:
            return True
        self._write_pending(left, status)
        n_metrics = sum(r[0] == "metric" for r in left)
        print(f"[rodexp] warning: MLflow at {self.uri} did not receive {n_metrics} metric "
              f"value(s) and {len(left) - n_metrics} other record(s) of run {self.run_id} "
              f"({up.last_error or 'no answer in time'}); they are kept in {self.run_dir}: "
              f"run `rodexp --recover {self.run_dir}` once the store is reachable",
              file=sys.stderr, flush=True)
        return False

    def _write_pending(self, left: list, status: str) -> None:
        lines = []
        for rec in left:
            kind = rec[0]
            if kind == "params":
                lines.append({"op": "params", "params": {p.key: p.value for p in rec[1]}})
            elif kind == "tags":
                lines.append({"op": "tags", "tags": {t.key: t.value for t in rec[1]}})
            elif kind == "artifact":
                lines.append({"op": "artifact", "local": rec[1], "artifact_path": rec[2]})
            elif kind == "terminate":
                lines.append({"op": "terminate", "status": rec[1]})
        if not any(x["op"] == "terminate" for x in lines):
            lines.append({"op": "terminate", "status": status})
        with open(self.run_dir / PENDING_FILE, "a") as f:
            for x in lines:
                f.write(json.dumps({"run_id": self.run_id, **x}) + "\n")


class RunContext:
    """What a task sees: the config, its run folder, plugin creation, and logging.

    Attributes: ``cfg`` (the resolved config), ``run_dir``, ``output_root``, ``cache_dir``,
    ``seed``, ``run_id``, ``tracker``, ``overrides`` (the command line's overrides of this
    job, e.g. ``["features=pca", "features.p=2"]``).
    """

    def __init__(self, cfg: Any, run_dir: Path, tracker: Tracker,
                 overrides: list[str] | None = None) -> None:
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.output_root = output_root(cfg)
        self.cache_dir = self.output_root / "cache"
        self.seed = int(cfg.get("seed", 0) or 0)
        self.tracker = tracker
        self.run_id = tracker.run_id
        self.overrides = list(overrides or [])

    def create(self, kind: str, **overrides: Any) -> Any:
        """Instantiate the plugin selected in config group ``kind``."""
        from rodexp import registry

        node = self.cfg.get(kind)
        if node is None:
            raise registry.PluginConfigError(
                f"this run's config selects no {kind} plugin; choose one with {kind}=NAME "
                f"(registered: {', '.join(registry.available(kind))})"
            )
        return registry.create_from_config(kind, node, **overrides)

    def log_metric(self, key: str, value: Any, step: int | None = None) -> None:
        self.tracker.log_metric(key, value, step)

    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None) -> None:
        self.tracker.log_metrics(metrics, step)

    def log_params(self, params: Mapping[str, Any]) -> None:
        self.tracker.log_params(params)

    def log_artifact(self, local_path: str | Path, artifact_path: str | None = None) -> None:
        self.tracker.log_artifact(local_path, artifact_path)

    def log_dict(self, obj: Any, filename: str) -> Path:
        return self.tracker.log_dict(obj, filename)

    def log_text(self, text: str, filename: str) -> Path:
        return self.tracker.log_text(text, filename)

    def log_figure(self, fig: Any, filename: str) -> Path:
        return self.tracker.log_figure(fig, filename)

    def set_tag(self, key: str, value: Any) -> None:
        self.tracker.set_tag(key, value)


# -- sweeps ------------------------------------------------------------------------------


def read_parent(sweep_dir: str | Path) -> str | None:
    path = Path(sweep_dir) / PARENT_FILE
    if not path.exists():
        return None
    return json.loads(path.read_text()).get("run_id")


def _close_parent_if_open(uri: str, run_id: str, timeout_s: float = 5.0) -> None:
    """atexit: a sweep that died before ``on_multirun_end`` leaves no RUNNING parent. Bounded:
    with a store that does not answer it gives up after ``timeout_s`` (``--recover SWEEP_DIR``
    closes it later)."""
    def close() -> None:
        try:
            client = _client(uri)
            if client.get_run(run_id).info.status == "RUNNING":
                client.set_tag(run_id, "rodexp.error", "the sweep ended before all jobs reported")
                client.set_terminated(run_id, "FAILED")
        except Exception:  # noqa: BLE001 - best effort at interpreter exit
            pass

    t = threading.Thread(target=close, daemon=True)
    t.start()
    t.join(timeout_s)


def close_open_parents(timeout_s: float = 1.0) -> None:
    """Close (FAILED) the sweep parents this process opened and did not close, within
    ``timeout_s`` in all (the fast exit after Ctrl-C, which skips ``atexit``)."""
    t0 = time.monotonic()
    for uri, run_id in list(OPEN_PARENTS):
        _close_parent_if_open(uri, run_id, max(0.05, timeout_s - (time.monotonic() - t0)))
    OPEN_PARENTS.clear()


def _experiment_name(cfg: Any) -> str:
    try:
        return str(cfg.task.name)
    except Exception:  # noqa: BLE001
        return "rodexp"


def _callback_base() -> type:
    try:
        from hydra.experimental.callback import Callback

        return Callback
    except ImportError:  # pragma: no cover
        return object


def count_config_errors(sweep_dir: str | Path) -> int:
    """Jobs of a sweep that stopped at a config error (``<job dir>/config_error.txt``)."""
    return sum(1 for _ in Path(sweep_dir).glob(f"*/{CONFIG_ERROR_FILE}"))


class SweepCallback(_callback_base()):  # type: ignore[misc]
    """Hydra callback: one MLflow parent run per multirun, created before any job starts."""

    def __init__(self, **_: Any) -> None:
        pass

    def on_multirun_start(self, config: Any, **kwargs: Any) -> None:
        from rodexp.cli import exit_on_user_error

        sweep_dir = Path(str(config.hydra.sweep.dir)).resolve()
        sweep_dir.mkdir(parents=True, exist_ok=True)
        root = output_root(config)
        uri = tracking_uri(root)
        with exit_on_user_error("tracking error"):
            check_store(uri)
        client = _client(uri)
        exp_id = get_or_create_experiment(client, _experiment_name(config), root, uri)
        overrides = list(config.hydra.overrides.task)
        run = _retry(
            client.create_run,
            exp_id,
            run_name=f"sweep {sweep_dir.name}",
            tags={
                TAG_SWEEP: str(sweep_dir),
                TAG_KIND: "sweep",
                TAG_OVERRIDES: " ".join(overrides),
                TAG_TASK: _experiment_name(config),
            },
        )
        run_id = run.info.run_id
        _retry(client.set_tag, run_id, TAG_SWEEP_ID, run_id)
        (sweep_dir / PARENT_FILE).write_text(
            json.dumps({"run_id": run_id, "experiment_id": exp_id, "tracking_uri": uri,
                        "sweep_id": run_id})
        )
        LAST_SWEEP.clear()
        LAST_SWEEP.update({"parent_run_id": run_id, "n_failed": None})
        atexit.register(_close_parent_if_open, uri, run_id)
        OPEN_PARENTS.append((uri, run_id))
        print(f"[rodexp] sweep {sweep_dir} -> MLflow parent run {run.info.run_id}", flush=True)

    def on_multirun_end(self, config: Any, **kwargs: Any) -> None:
        sweep_dir = Path(str(config.hydra.sweep.dir)).resolve()
        parent = read_parent(sweep_dir)
        if parent is None:
            return
        client = _client(tracking_uri(output_root(config)))
        # every experiment: a sweep over task=... puts its jobs in several experiments
        exp_ids = [e.experiment_id for e in client.search_experiments()]
        children = client.search_runs(
            exp_ids, filter_string=f"tags.mlflow.parentRunId = '{parent}'", max_results=50000
        )
        statuses = [r.info.status for r in children]
        n_config = count_config_errors(sweep_dir)  # jobs that never got a run
        n_failed = sum(s != "FINISHED" for s in statuses) + n_config
        client.set_tag(parent, "rodexp.n_jobs", len(statuses) + n_config)
        client.set_tag(parent, "rodexp.n_failed", n_failed)
        LAST_SWEEP.update({"parent_run_id": parent, "n_jobs": len(statuses) + n_config,
                           "n_failed": n_failed})
        if n_failed:
            print(f"[rodexp] sweep: {n_failed} of {len(statuses) + n_config} jobs did not "
                  f"finish (MLflow parent run {parent} marked FAILED)", file=sys.stderr,
                  flush=True)
        try:
            self._summarize(config, client, parent, sweep_dir, children)
        finally:
            client.set_terminated(parent, "FINISHED" if n_failed == 0 else "FAILED")
            OPEN_PARENTS[:] = [p for p in OPEN_PARENTS if p[1] != parent]

    @staticmethod
    def _summarize(config, client, parent, sweep_dir, children) -> None:
        """If the task class defines ``sweep_summary(runs) -> str`` (markdown), write it to
        ``<sweep dir>/summary.md``, log it on the parent run and print it."""
        from rodexp import registry

        try:
            cls = registry.get_class("task", str(config.task.name))
        except Exception:  # noqa: BLE001 - a sweep over tasks: no single summary
            return
        summary = getattr(cls, "sweep_summary", None)
        if not callable(summary):
            return
        finished = [r for r in children if r.info.status == "FINISHED"]
        text = summary(sorted(finished, key=lambda r: int(r.data.tags.get(TAG_JOB, 0))))
        if not text:
            return
        path = Path(sweep_dir) / "summary.md"
        path.write_text(text)
        client.log_artifact(parent, str(path))
        print(f"[rodexp] sweep summary ({path}):\n{text}", flush=True)


def run_name(task: str, overrides: list[str], job: int | None = None) -> str:
    """What the runs table shows: ``deform estimator=bfgs controller.H=8`` (a stand-alone
    run), ``deform #3 estimator=bfgs`` (job 3 of a sweep); at most 250 characters."""
    head = task if job is None else f"{task} #{job}"
    return (head + (" " + " ".join(overrides) if overrides else ""))[:250]


def ui_address(uri: str, experiment_id: str | None, run_id: str | None = None) -> str:
    """Where to look at a run: ``mlflow ui ...`` and the page that opens on the runs table."""
    page = f"#/experiments/{experiment_id}/runs" + (f"/{run_id}" if run_id else "") \
        if experiment_id else ""
    if uri.startswith("sqlite:"):
        return f"mlflow ui --backend-store-uri {uri}, then http://127.0.0.1:5000/{page}"
    if uri.startswith(("http://", "https://")):
        return uri.rstrip("/") + "/" + page
    return uri


def start_run(cfg: Any, run_dir: Path, hydra_cfg: Any | None) -> Tracker:
    """Create the MLflow run of one job (after :func:`check_store`) and queue its params,
    tags and config artifacts; write ``<run dir>/mlflow_run.json`` (what ``--recover`` needs)."""
    from omegaconf import OmegaConf

    from rodexp import environment

    root = output_root(cfg)
    uri = tracking_uri(root)
    check_store(uri)
    client = _client(uri)
    exp_name = _experiment_name(cfg)
    try:
        exp_id = get_or_create_experiment(client, exp_name, root, uri)
    except Exception as exc:  # noqa: BLE001 - a store that answered the check but fails here
        raise TrackingStoreError(f"MLflow tracking store {uri}: cannot open experiment "
                                 f"{exp_name!r}: {type(exc).__name__}: "
                                 f"{str(exc).splitlines()[0] if str(exc) else ''}") from None
    run_dir = Path(run_dir)
    tags: dict[str, str] = {TAG_TASK: exp_name, TAG_KIND: "job", "rodexp.run_dir": str(run_dir)}
    overrides: list[str] = []
    job = None
    if hydra_cfg is not None:
        overrides = list(hydra_cfg.overrides.task)
        tags[TAG_OVERRIDES] = " ".join(overrides)
        from hydra.types import RunMode

        if hydra_cfg.mode == RunMode.MULTIRUN:
            sweep_dir = Path(str(hydra_cfg.sweep.dir)).resolve()
            tags[TAG_SWEEP] = str(sweep_dir)
            tags[TAG_JOB] = str(hydra_cfg.job.num)
            job = int(hydra_cfg.job.num)
            parent = read_parent(sweep_dir)
            if parent:
                tags["mlflow.parentRunId"] = parent
                tags[TAG_SWEEP_ID] = parent
    params = params_from_config(cfg)
    if OmegaConf.select(cfg, "task.fit.model", default=None):
        # the loaded model's own config becomes the features.* params (artifacts.py)
        params = {k: v for k, v in params.items()
                  if k != "features" and not k.startswith("features.")}
        tags["rodexp.features_config"] = "model (logged when it is loaded)"
    env_dir, env_tags = environment.record(run_dir / "environment")
    tags.update(env_tags)
    try:
        run = _retry(client.create_run, exp_id, run_name=run_name(exp_name, overrides, job),
                     tags=tags)
    except Exception as exc:  # noqa: BLE001
        raise TrackingStoreError(f"MLflow tracking store {uri}: cannot create a run: "
                                 f"{type(exc).__name__}: "
                                 f"{str(exc).splitlines()[0] if str(exc) else ''}") from None
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / RUN_FILE).write_text(json.dumps(
        {"run_id": run.info.run_id, "experiment_id": exp_id, "tracking_uri": uri,
         "run_dir": str(run_dir)}, indent=2))
    tracker = Tracker(uri, run.info.run_id, run_dir, experiment_id=exp_id, name=exp_name)
    tracker.log_params(params)
    cfg_path = run_dir / "config.yaml"
    cfg_path.write_text(OmegaConf.to_yaml(cfg, resolve=True))
    tracker.log_artifact(cfg_path)
    tracker.log_artifact(env_dir, "environment")
    hydra_dir = run_dir / ".hydra"
    if hydra_dir.is_dir():
        tracker.log_artifact(hydra_dir, ".hydra")
    return tracker


def failure_artifact(tracker: Tracker, exc: BaseException) -> None:
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    try:
        tracker.log_text(text, "error.txt")
        tracker.set_tag("rodexp.error", f"{type(exc).__name__}: {exc}"[:5000])
    except Exception:  # noqa: BLE001 - never hide the original error
        pass


def runs_of(experiment: str, uri: str | None = None, filter_string: str = "") -> list[Any]:
    """All runs of one experiment (task), newest first: a convenience for scripts/tests."""
    client = _client(uri or tracking_uri())
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return []
    return list(
        client.search_runs([exp.experiment_id], filter_string, order_by=["start_time DESC"])
    )


def iter_metric_history(run_id: str, key: str, uri: str | None = None) -> Iterable[Any]:
    return _client(uri or tracking_uri()).get_metric_history(run_id, key)
