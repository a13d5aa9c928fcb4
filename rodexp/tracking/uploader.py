"""The one background thread that sends a run's records to MLflow (see :mod:`rodexp.tracking`).

A record leaves the queue only once MLflow has it; when the store does not answer, the thread
backs off (1, 2, 4 ... 30 s) and tries again while the loop runs on; a record the store
refuses outright is dropped with a warning.
"""

from __future__ import annotations

import collections
import sys
import threading
import time
from pathlib import Path
from typing import Any

from rodexp.tracking.store import TrackingStoreError, check_store, retry

MAX_BATCH_METRICS = 1000
MAX_BACKOFF_S = 30.0  # the uploader's longest wait between two attempts
# MLflow error codes that mean "this record is refused", not "the store is away"
_PERMANENT_CODES = {"INVALID_PARAMETER_VALUE", "RESOURCE_DOES_NOT_EXIST",
                    "RESOURCE_ALREADY_EXISTS", "BAD_REQUEST", "INVALID_STATE",
                    "PERMISSION_DENIED", "UNAUTHENTICATED"}



def _line(exc: BaseException) -> str:
    """The first line of an error's message (its repr when it has none)."""
    return (str(exc).splitlines() or [repr(exc)])[0]


def _permanent(exc: BaseException) -> bool:
    """True when the store refused the record itself (retrying cannot help)."""
    if isinstance(exc, (FileNotFoundError, IsADirectoryError, TypeError, ValueError)) and \
            not hasattr(exc, "error_code"):
        return True
    return getattr(exc, "error_code", None) in _PERMANENT_CODES


class Uploader:
    """The one thread that sends a run's records to MLflow, in order (module docstring).

    Records are tuples of plain data: ``("metric", (key, value, timestamp_ms, step))``,
    ``("params", [(key, value)])``, ``("tags", [(key, value)])``, ``("artifact", local path,
    artifact path or None)``, ``("terminate", status)``, and first, when the run is created
    here, ``("create", keyword arguments of create_run)``. Consecutive metrics are sent as
    one ``log_batch``. ``client``: a sink (:mod:`rodexp.tracking.sink`).

    ``run_id`` is None until the run exists (``created`` is set then, and also when its
    creation failed: ``create_error`` says why, and nothing more is sent);
    ``on_created(experiment_id, run_id)`` is called in this thread when it was created here.
    """

    def __init__(self, client: Any, uri: str, run_id: str | None, flush_every_s: float,
                 flush_every_n: int, on_created: Any = None, name: str = "") -> None:
        self.client, self.uri, self.run_id = client, uri, run_id
        self.on_created = on_created
        self.created = threading.Event()
        if run_id is not None:
            self.created.set()
        self.create_error = ""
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
        self._thread = threading.Thread(
            target=self._run, name=f"rodexp-mlflow-{name or (run_id or '')[:8]}", daemon=True)
        self._thread.start()

    # -- the caller's side (never blocks on the network) ----------------------------------
    def put(self, records: list, urgent: bool = False, first: bool = False) -> None:
        """Queue ``records`` (``first``: ahead of the queued ones, behind a call in hand and
        behind the run's creation)."""
        if not records:
            return
        with self._cv:
            was_empty = not self._queue
            if first:  # behind a create still queued (retried): nothing goes before the run
                at = 1 if self._queue and self._queue[0][0] == "create" else 0
                for i, rec in enumerate(records):
                    self._queue.insert(at + i, rec)
            else:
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
                # woken (flush, terminate, wake): try again at once, not a flush period later
                self._urgent, self._wakeup = self._wakeup, False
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
            retry(c.log_batch, self.run_id, metrics=[r[1] for r in batch])
        elif kind == "params":
            retry(c.log_batch, self.run_id, params=batch[0][1])
        elif kind == "tags":
            retry(c.log_batch, self.run_id, tags=batch[0][1])
        elif kind == "artifact":
            local, artifact_path = batch[0][1], batch[0][2]
            if Path(local).is_dir():
                retry(c.log_artifacts, self.run_id, str(local), artifact_path)
            else:
                retry(c.log_artifact, self.run_id, str(local), artifact_path)
        elif kind == "terminate":
            retry(c.set_terminated, self.run_id, batch[0][1])
        elif kind == "create":  # the sink's create_run retries a busy database itself
            exp_id, run_id = c.create_run(**batch[0][1])
            self.run_id = run_id
            if self.on_created is not None:
                self.on_created(exp_id, run_id)
            self.created.set()
        else:  # pragma: no cover - only the kinds above are queued
            raise ValueError(f"unknown record {kind!r}")

    def _away(self, batch: list, exc: BaseException, what: str, who: str) -> bool:
        """The store did not take ``batch`` and may be back later: queue it again, say so
        once per outage (not once the uploader is stopping); False (back off)."""
        self._put_back(batch)
        if self.down_since is None and not self._stop:
            self.down_since = time.monotonic()
            print(f"[rodexp] warning: the MLflow store {self.uri} {what} "
                  f"({type(exc).__name__}: {_line(exc)[:200]}); the {who} goes on, its "
                  "records are kept in the run folder and sent when the store is back",
                  file=sys.stderr, flush=True)
        self.last_error = f"{type(exc).__name__}: {_line(exc)[:300]}"
        return False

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
                if batch[0][0] == "create" and _permanent(exc):
                    # refused: no run, so nothing else can be sent (Tracker.terminate keeps
                    # the records for rodexp --recover, which creates the run)
                    self.create_error = _line(exc)
                    with self._cv:
                        self._inflight = []
                        self._queue.appendleft(batch[0])
                        self._stop = True
                    self.created.set()
                    return True
                if batch[0][0] == "create":  # the store is away: wait for it, never drop
                    return self._away(batch, exc, "does not create the run yet", "job")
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
                return self._away(batch, exc, "does not answer", "run")
            with self._cv:
                self._inflight = []
            self.n_sent += len(batch)
            self._failures = 0
            if self.down_since is not None:
                print(f"[rodexp] the MLflow store {self.uri} answers again", file=sys.stderr,
                      flush=True)
                self.down_since = None
        return True


