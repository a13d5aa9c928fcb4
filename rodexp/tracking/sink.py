"""Where a run's records go: MLflow's client in this process, or in a helper process.

The uploader (:mod:`rodexp.tracking.uploader`) sends plain records, no MLflow objects:
metrics ``(key, value, timestamp_ms, step)``, params and tags ``(key, value)``, artifacts by
path, the run's creation and its final status. A *sink* takes them:

* :class:`LocalSink`: MLflow's client in this process (MLflow is imported when first used).
* :class:`ProcessSink`: the same client in a helper process (``python -m
  rodexp.tracking.worker``), started by the ``rodexp`` command before Hydra composes the
  config. Importing MLflow and opening its SQLite store take about 2.5 s (MLflow's client,
  SQLAlchemy, alembic and MLflow's 75 table models; ``scripts/bench_startup`` measures it as
  the "MLflow floor"); in the helper they overlap the job's own start (Hydra, the task's
  imports, the features) instead of preceding it, and the run is created there as the first
  record (a stand-alone job reads its run id from the uploader, :attr:`Tracker.run_id`).
  Every call waits for the helper's answer, so the uploader's rules (a record leaves its queue
  once MLflow has it, retries, backoff, the pending file) are the same as in-process.
  If the helper ends (killed, crashed), the sink says so once on stderr and goes on with a
  :class:`LocalSink` in this process: nothing is lost, it only costs MLflow's import here.
  (The call in hand is made again: if the helper had done it but not answered, a batch of
  metrics may arrive twice, or a second run be created; only a helper killed in that
  instant does this.)

Which one a job uses: :mod:`rodexp.tracking.spawn` (``RODEXP_MLFLOW_PROCESS``).
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

from rodexp.tracking import spawn
from rodexp.tracking.store import (
    TrackingStoreError,
    get_or_create_experiment,
    open_client,
    retry,
)

CLOSE_WAIT_S = 10.0  # close(): how long the helper may take to end before it is killed


class LocalSink:
    """MLflow's client in this process, opened at the first call (module docstring)."""

    def __init__(self, uri: str, client: Any = None) -> None:
        self.uri = uri
        self._client = client

    @property
    def client(self) -> Any:
        if self._client is None:
            self._client = open_client(self.uri)
        return self._client

    def create_run(self, experiment: str, root: str, run_name: str,
                   tags: dict[str, str]) -> tuple[str, str]:
        """Create the run in experiment ``experiment`` (created with its artifacts under
        ``root``/mlartifacts if new); ``(experiment_id, run_id)``. TrackingStoreError when
        the store refuses."""
        uri, client = self.uri, self.client
        try:
            exp_id = get_or_create_experiment(client, experiment, Path(root), uri)
        except Exception as exc:  # noqa: BLE001 - a store that answered the check fails here
            raise _store_error(f"MLflow tracking store {uri}: cannot open experiment "
                               f"{experiment!r}: {_first_line(exc)}", exc) from None
        try:
            run = retry(client.create_run, exp_id, run_name=run_name, tags=tags)
        except Exception as exc:  # noqa: BLE001
            raise _store_error(f"MLflow tracking store {uri}: cannot create a run: "
                               f"{_first_line(exc)}", exc) from None
        return exp_id, run.info.run_id

    def log_batch(self, run_id: str, metrics=(), params=(), tags=()) -> None:
        """metrics: ``(key, value, timestamp_ms, step)``; params, tags: ``(key, value)``."""
        from mlflow.entities import Metric, Param, RunTag

        self.client.log_batch(
            run_id, metrics=[Metric(key=k, value=v, timestamp=t, step=s) for k, v, t, s in metrics],
            params=[Param(k, v) for k, v in params], tags=[RunTag(k, v) for k, v in tags])

    def log_artifact(self, run_id: str, local: str, artifact_path: str | None = None) -> None:
        self.client.log_artifact(run_id, local, artifact_path)

    def log_artifacts(self, run_id: str, local: str, artifact_path: str | None = None) -> None:
        self.client.log_artifacts(run_id, local, artifact_path)

    def set_terminated(self, run_id: str, status: str) -> None:
        self.client.set_terminated(run_id, status)

    def close(self, wait_s: float = 0.0) -> None:  # noqa: ARG002 - as ProcessSink.close
        pass


def _store_error(message: str, cause: BaseException) -> TrackingStoreError:
    """TrackingStoreError with the cause's MLflow ``error_code`` (the uploader tells a refusal,
    which it gives up on, from a store that is away, which it waits for)."""
    err = TrackingStoreError(message)
    code = getattr(cause, "error_code", None)
    if code is not None:
        err.error_code = str(code)
    return err


def _first_line(exc: BaseException) -> str:
    text = str(exc)
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}"


class RemoteError(Exception):
    """An error raised in the helper process, with MLflow's ``error_code`` if it had one."""

    def __init__(self, message: str, error_code: str | None = None) -> None:
        super().__init__(message)
        if error_code is not None:
            self.error_code = error_code


#: error types the helper sends back as themselves, subclasses as these (the uploader
#: classifies errors by these types and by MLflow's error code)
_KINDS = (TrackingStoreError, FileNotFoundError, IsADirectoryError, TypeError, ValueError)
_AS_THEMSELVES = {t.__name__: t for t in _KINDS}


def describe(exc: BaseException) -> tuple[str, str, str | None]:
    """What the helper sends back of an error: (type name, message, MLflow error code); the
    type is the first of :data:`_KINDS` it is an instance of, else its own name."""
    code = getattr(exc, "error_code", None)
    kind = next((t.__name__ for t in _KINDS if isinstance(exc, t)), type(exc).__name__)
    message = str(exc) if kind == type(exc).__name__ else f"{type(exc).__name__}: {exc}"
    return kind, message, None if code is None else str(code)


def rebuild(desc: tuple[str, str, str | None]) -> Exception:
    """The exception of :func:`describe`'s answer, for this process."""
    name, message, code = desc
    cls = _AS_THEMSELVES.get(name)
    if cls is not None:
        exc = cls(message)
        if code is not None:
            exc.error_code = code
        return exc
    return RemoteError(f"{name}: {message}" if message else name, code)


class ProcessSink:
    """A :class:`LocalSink` in the helper process ``python -m rodexp.tracking.worker``
    (module docstring), given its ``Popen`` (:func:`rodexp.tracking.spawn.popen`;
    :meth:`for_command` takes the command's); :meth:`bind` names the store."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.uri: str | None = None
        self._lock = threading.Lock()
        self._local: LocalSink | None = None
        self._bound = False  # the helper was told the store (at the first call)
        self._closing = False
        self._setting: tuple[dict[str, str], str] = ({}, "")  # environment, folder at bind
        self.ended = ""  # why the helper is no longer used ("" while it is)

    @classmethod
    def for_command(cls, argv: list[str]) -> ProcessSink | None:
        """The helper of the command with ``argv``: the one :mod:`rodexp.launch` started,
        else a new one if :func:`spawn.wanted` (ValueError: a bad RODEXP_MLFLOW_PROCESS,
        OSError: no process could be started)."""
        if spawn.STARTED:
            return cls(spawn.STARTED.pop())
        proc = spawn.start(argv)
        return cls(proc) if proc is not None else None

    @property
    def in_process(self) -> bool:
        """True once the records go through this process's own client (helper ended)."""
        return self._local is not None

    def bind(self, uri: str) -> None:
        """Use the store ``uri``; the helper is told with the first call (no wait here),
        with this process's environment and folder as they are now (a job's
        ``hydra.job.env_set``, a relative store path)."""
        self.uri = uri
        self._setting = (dict(os.environ), os.getcwd())

    def _ask(self, name: str, *args: Any, **kwargs: Any) -> tuple[bool, Any]:
        pickle.dump((name, args, kwargs), self.proc.stdin)
        self.proc.stdin.flush()
        return pickle.load(self.proc.stdout)

    def _call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        with self._lock:
            if self._closing and self._local is None:
                raise ConnectionError("the MLflow helper process was stopped")
            if self._local is None:
                try:
                    answer = None
                    if not self._bound:
                        ok, answer = self._ask("bind", self.uri, *self._setting)
                        self._bound = ok
                    if answer is None:
                        ok, answer = self._ask(name, *args, **kwargs)
                except (OSError, EOFError, pickle.UnpicklingError) as exc:
                    if self._closing:  # stopped by close(): the job no longer waits for it
                        raise ConnectionError("the MLflow helper process was stopped") from None
                    self._fall_back(exc)
                else:
                    if ok:
                        return answer
                    raise rebuild(answer)
            return getattr(self._local, name)(*args, **kwargs)

    def _fall_back(self, exc: BaseException) -> None:
        code = self.proc.poll()
        how = f"exit status {code}" if code is not None else type(exc).__name__
        self.ended = f"the MLflow helper process ended ({how})"
        print(f"[rodexp] warning: {self.ended}; this process sends the run's records itself",
              file=sys.stderr, flush=True)
        self._local = LocalSink(self.uri or "")
        self._stop_helper()

    def create_run(self, *args: Any, **kwargs: Any) -> tuple[str, str]:
        return self._call("create_run", *args, **kwargs)

    def log_batch(self, run_id: str, metrics=(), params=(), tags=()) -> None:
        self._call("log_batch", run_id, list(metrics), list(params), list(tags))

    def log_artifact(self, run_id: str, local: str, artifact_path: str | None = None) -> None:
        self._call("log_artifact", run_id, local, artifact_path)

    def log_artifacts(self, run_id: str, local: str, artifact_path: str | None = None) -> None:
        self._call("log_artifacts", run_id, local, artifact_path)

    def set_terminated(self, run_id: str, status: str) -> None:
        self._call("set_terminated", run_id, status)

    def close(self, wait_s: float = 0.5) -> None:
        """End the helper (every call it answered is in the store); idempotent. It exits
        at once when its input closes; a thread reaps it (killed after ``CLOSE_WAIT_S``).
        A helper that was never used (a config error) is killed at once: it has nothing to
        send, and would otherwise finish importing MLflow first; so is one still busy with a
        call after ``wait_s`` (the call is given up: the uploader lists it as not sent).
        A call the helper had done but not yet answered is then in the store all the same (a
        run created in that instant stays RUNNING until ``rodexp --recover``, which finds it
        by its ``rodexp.run_dir`` tag)."""
        self._closing = True
        if not self._lock.acquire(timeout=wait_s):
            if self._local is not None:  # this process's own client is in a call: the job
                self.ended = self.ended or "closed"  # does not wait for it (a daemon thread)
                return
            # a call in hand that the job no longer waits for (terminate's budget is spent)
            self.proc.kill()
            if not self._lock.acquire(timeout=CLOSE_WAIT_S):
                return
        try:
            if not self.ended:
                self.ended = "closed"
            if not self._bound and self.proc.poll() is None:
                self.proc.kill()
            self._stop_helper()
        finally:
            self._lock.release()

    def _stop_helper(self) -> None:
        proc = self.proc
        for stream in (proc.stdin, proc.stdout):
            try:
                stream.close()
            except OSError:
                pass
        if proc.poll() is None:
            threading.Thread(target=_reap, args=(proc,), daemon=True,
                             name="rodexp-mlflow-reap").start()


def _reap(proc: subprocess.Popen) -> None:
    try:
        proc.wait(timeout=CLOSE_WAIT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
