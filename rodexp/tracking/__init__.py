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
(:class:`~rodexp.tracking.uploader.Uploader`) that sends the queued records in order: metrics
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

from rodexp.tracking.context import RunContext
from rodexp.tracking.params import MAX_PARAM_KEY, MAX_PARAM_VALUE, flatten, params_from_config
from rodexp.tracking.run import (
    FINAL_FLUSH_S,
    INTERRUPT_FLUSH_S,
    Tracker,
    _where_main_thread_is,
    failure_artifact,
    run_name,
    start_run,
)
from rodexp.tracking.store import (
    CHECK_TIMEOUT_S,
    CONFIG_ERROR_FILE,
    HTTP_DEFAULTS,
    PARENT_FILE,
    PENDING_FILE,
    RUN_FILE,
    TAG_JOB,
    TAG_KIND,
    TAG_OVERRIDES,
    TAG_SWEEP,
    TAG_SWEEP_ID,
    TAG_TASK,
    TrackingStoreError,
    announce_if_new,
    bound_http_retries,
    check_store,
    experiment_name,
    get_or_create_experiment,
    open_client,
    output_root,
    retry,
    sqlite_path,
    tracking_uri,
    ui_address,
)
from rodexp.tracking.sweep import (
    LAST_SWEEP,
    OPEN_PARENTS,
    SweepCallback,
    _close_parent_if_open,
    close_open_parents,
    count_config_errors,
    read_parent,
)
from rodexp.tracking.uploader import MAX_BACKOFF_S, MAX_BATCH_METRICS, Uploader

__all__ = [
    "CHECK_TIMEOUT_S", "CONFIG_ERROR_FILE", "FINAL_FLUSH_S", "HTTP_DEFAULTS", "INTERRUPT_FLUSH_S",
    "LAST_SWEEP", "MAX_BACKOFF_S", "MAX_BATCH_METRICS", "MAX_PARAM_KEY", "MAX_PARAM_VALUE",
    "OPEN_PARENTS", "PARENT_FILE", "PENDING_FILE", "RUN_FILE", "RunContext", "SweepCallback",
    "TAG_JOB", "TAG_KIND", "TAG_OVERRIDES", "TAG_SWEEP", "TAG_SWEEP_ID", "TAG_TASK", "Tracker",
    "TrackingStoreError", "Uploader", "_close_parent_if_open", "_where_main_thread_is",
    "announce_if_new", "bound_http_retries", "check_store", "close_open_parents",
    "count_config_errors", "experiment_name", "failure_artifact", "flatten",
    "get_or_create_experiment", "open_client", "output_root", "params_from_config", "read_parent",
    "retry", "run_name", "sqlite_path", "start_run", "tracking_uri", "ui_address",
]
