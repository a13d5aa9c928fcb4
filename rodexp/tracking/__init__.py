"""MLflow tracking: runs, sweep grouping, params, per-step metrics, artifacts.

The package, by job: :mod:`~rodexp.tracking.store` (tracking URI, start-up check, client,
experiment), :mod:`~rodexp.tracking.params` (config -> params),
:mod:`~rodexp.tracking.uploader` (the background thread), :mod:`~rodexp.tracking.run`
(:class:`Tracker`, run start, failure artifact), :mod:`~rodexp.tracking.context` (what a task
sees), :mod:`~rodexp.tracking.sweep` (the parent run per sweep); :mod:`rodexp.recovery` sends
what a run left behind. Everything is importable from ``rodexp.tracking``.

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
are written there before they are sent. Figures are rendered last, once the task's results are
recorded (:meth:`Tracker.log_figure`). MLflow gets everything from ONE background thread
(:class:`~rodexp.tracking.uploader.Uploader`) that sends the queued records in order
through a *sink* (:mod:`~rodexp.tracking.sink`): MLflow's client in this process, or, for a
stand-alone ``rodexp`` job, in a helper process started with the command
(:mod:`~rodexp.tracking.spawn`, ``RODEXP_MLFLOW_PROCESS``), so that MLflow's import and the
opening of its store overlap the job's own start; the run is then created by the uploader
as its first record, and :attr:`Tracker.run_id` waits for it. The records are the same
either way: metrics
in batches (at most every ``flush_every_s`` seconds or ``flush_every_n`` values), params, tags,
artifacts, and at the end the run's status; MLflow's ``log_batch`` keeps each request within
its limits. A record leaves the queue only once MLflow has it. When the store does not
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
With the helper process, the run itself is created a few seconds later, while the task runs
(how, is written to ``<run dir>/mlflow_create.json`` first). A store that refuses it then
(an experiment of that name that was deleted, say) is reported when the job ends (``[rodexp]
tracking error: ...``, exit status 2); a store that does not answer then is waited for like
any other record. Either way, and for a job killed or interrupted before its run existed
(its first 2-3 s), the record stays in the run folder and ``rodexp --recover RUN_DIR``
creates the run and sends it. If the helper ends (killed, crashed), the job's own process
sends the rest, with a warning; a helper that hangs is stopped once ``terminate``'s budget is
spent (what it had not answered is listed as not sent).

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

import importlib
from typing import Any

#: where each name of this package lives (imported when first used: the MLflow helper
#: process, :mod:`rodexp.tracking.worker`, needs only :mod:`~rodexp.tracking.sink`)
_WHERE = {
    "RunContext": "context",
    "MAX_PARAM_KEY": "params",
    "MAX_PARAM_VALUE": "params",
    "flatten": "params",
    "params_from_config": "params",
    "FINAL_FLUSH_S": "run",
    "INTERRUPT_FLUSH_S": "run",
    "Tracker": "run",
    "_where_main_thread_is": "run",
    "failure_artifact": "run",
    "run_name": "run",
    "start_run": "run",
    "write_run_file": "run",
    "CHECK_TIMEOUT_S": "store",
    "CONFIG_ERROR_FILE": "store",
    "CREATE_FILE": "store",
    "HTTP_DEFAULTS": "store",
    "PARENT_FILE": "store",
    "PENDING_FILE": "store",
    "RUN_FILE": "store",
    "TAG_JOB": "store",
    "TAG_KIND": "store",
    "TAG_OVERRIDES": "store",
    "TAG_SWEEP": "store",
    "TAG_SWEEP_ID": "store",
    "TAG_TASK": "store",
    "TrackingStoreError": "store",
    "announce_if_new": "store",
    "bound_http_retries": "store",
    "check_store": "store",
    "experiment_name": "store",
    "get_or_create_experiment": "store",
    "open_client": "store",
    "output_root": "store",
    "retry": "store",
    "sqlite_path": "store",
    "tracking_uri": "store",
    "ui_address": "store",
    "LAST_SWEEP": "sweep",
    "OPEN_PARENTS": "sweep",
    "SweepCallback": "sweep",
    "_close_parent_if_open": "sweep",
    "close_open_parents": "sweep",
    "count_config_errors": "sweep",
    "read_parent": "sweep",
    "MAX_BACKOFF_S": "uploader",
    "MAX_BATCH_METRICS": "uploader",
    "Uploader": "uploader",
}


__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'rodexp.tracking' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"rodexp.tracking.{module}"), name)
    globals()[name] = value  # bound once, as an import would
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
