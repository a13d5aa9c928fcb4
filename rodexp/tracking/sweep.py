"""Sweeps: one MLflow parent run per multirun (:class:`SweepCallback`), and its closing."""

from __future__ import annotations

import atexit
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

from rodexp.tracking.store import (
    CONFIG_ERROR_FILE,
    PARENT_FILE,
    TAG_JOB,
    TAG_KIND,
    TAG_OVERRIDES,
    TAG_SWEEP,
    TAG_SWEEP_ID,
    TAG_TASK,
    announce_if_new,
    check_store,
    experiment_name,
    get_or_create_experiment,
    open_client,
    output_root,
    retry,
    tracking_uri,
)

# the outcome of the last multirun of this process (read by rodexp.cli.main for the exit code)
LAST_SWEEP: dict[str, Any] = {}
# sweep parents opened by this process and not closed yet: (tracking URI, run id)
OPEN_PARENTS: list[tuple[str, str]] = []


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
            client = open_client(uri)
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
            announce_if_new(uri, check_store(uri))
        client = open_client(uri)
        exp_id = get_or_create_experiment(client, experiment_name(config), root, uri)
        overrides = list(config.hydra.overrides.task)
        run = retry(
            client.create_run,
            exp_id,
            run_name=f"sweep {sweep_dir.name}",
            tags={
                TAG_SWEEP: str(sweep_dir),
                TAG_KIND: "sweep",
                TAG_OVERRIDES: " ".join(overrides),
                TAG_TASK: experiment_name(config),
            },
        )
        run_id = run.info.run_id
        retry(client.set_tag, run_id, TAG_SWEEP_ID, run_id)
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
        client = open_client(tracking_uri(output_root(config)))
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


