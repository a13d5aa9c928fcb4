"""MLflow tracking: runs, sweep grouping, params, per-step metrics, artifacts.

Where runs go
-------------
The tracking URI is ``MLFLOW_TRACKING_URI`` if set, else the embedded default: a SQLite
database ``<outputs>/mlflow.db`` created on first use, with artifacts under
``<outputs>/mlartifacts``. Browse it with::

    mlflow ui --backend-store-uri sqlite:///$PWD/outputs/mlflow.db

One MLflow experiment per task (``deform``, ``generate``, ...). A run's params are the
resolved config flattened to dotted keys (``estimator.name``, ``controller.H``); the resolved
config (``config.yaml``) and Hydra's ``.hydra/`` folder are artifacts.

Durability
----------
Per-step metrics are appended to ``metrics.jsonl`` in the run folder as they happen
(flushed each line, so a killed process keeps every completed step) and sent to MLflow in
batches (at most every ``flush_every_s`` seconds or ``flush_every_n`` values) — one SQLite
transaction per metric would cost milliseconds per control step.

A run that raises is marked FAILED with its traceback as an artifact, and keeps what it
logged; an interrupted run (SIGINT, SIGTERM) is marked KILLED.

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
``atexit`` hook closes a parent that was left open).
"""

from __future__ import annotations

import atexit
import json
import math
import os
import sys
import time
import traceback
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

PARENT_FILE = "mlflow_parent.json"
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
    root.mkdir(parents=True, exist_ok=True)
    return "sqlite:///" + str((root / "mlflow.db").resolve())


def _client(uri: str):
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=uri)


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


class Tracker:
    """One MLflow run plus its local mirror in the run folder.

    Created by the CLI for every job; tasks see it through :class:`RunContext`.
    """

    def __init__(
        self,
        uri: str,
        run_id: str,
        run_dir: Path,
        flush_every_s: float = 2.0,
        flush_every_n: int = 500,
    ) -> None:
        from mlflow.entities import Metric  # noqa: F401 - fail early if mlflow is broken

        self.uri = uri
        self.run_id = run_id
        self.run_dir = Path(run_dir)
        self.client = _client(uri)
        self.flush_every_s = flush_every_s
        self.flush_every_n = flush_every_n
        self._pending: list[Any] = []
        self._last_flush = time.monotonic()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._jsonl = open(self.run_dir / "metrics.jsonl", "a", buffering=1)  # noqa: SIM115

    # -- metrics -------------------------------------------------------------------------
    def log_metric(self, key: str, value: Any, step: int | None = None) -> None:
        self.log_metrics({key: value}, step=step)

    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None) -> None:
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
            new.append(Metric(key=key, value=v, timestamp=now_ms, step=int(step or 0)))
        line = json.dumps(record) + "\n"
        # both in one go (two C calls), so an interrupt cannot split a step's metrics
        self._jsonl.write(line)
        self._pending.extend(new)
        if (
            len(self._pending) >= self.flush_every_n
            or time.monotonic() - self._last_flush >= self.flush_every_s
        ):
            self.flush()

    def flush(self) -> None:
        """Send the pending metrics; a batch leaves the queue only once MLflow has it, so an
        interrupt (Ctrl-C) during a send loses nothing: the final flush sends it again."""
        while self._pending:
            batch = self._pending[:MAX_BATCH_METRICS]
            _retry(self.client.log_batch, self.run_id, metrics=batch)
            del self._pending[: len(batch)]
        self._last_flush = time.monotonic()

    # -- params, tags, artifacts ---------------------------------------------------------
    def log_params(self, params: Mapping[str, Any]) -> None:
        from mlflow.entities import Param

        items = [Param(str(k)[:MAX_PARAM_KEY], str(v)[:MAX_PARAM_VALUE]) for k, v in params.items()]
        for i in range(0, len(items), MAX_BATCH_PARAMS):
            _retry(self.client.log_batch, self.run_id, params=items[i : i + MAX_BATCH_PARAMS])

    def set_tag(self, key: str, value: Any) -> None:
        _retry(self.client.set_tag, self.run_id, key, str(value))

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        from mlflow.entities import RunTag

        items = [RunTag(k, str(v)) for k, v in tags.items()]
        _retry(self.client.log_batch, self.run_id, tags=items)

    def log_artifact(self, local_path: str | Path, artifact_path: str | None = None) -> None:
        local_path = Path(local_path)
        if local_path.is_dir():
            _retry(self.client.log_artifacts, self.run_id, str(local_path), artifact_path)
        else:
            _retry(self.client.log_artifact, self.run_id, str(local_path), artifact_path)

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

    # -- end -----------------------------------------------------------------------------
    def terminate(self, status: str) -> None:
        try:
            self.flush()
        finally:
            try:
                self._jsonl.close()
            finally:
                _retry(self.client.set_terminated, self.run_id, status)


class RunContext:
    """What a task sees: the config, its run folder, plugin creation, and logging.

    Attributes: ``cfg`` (the resolved config), ``run_dir``, ``output_root``, ``cache_dir``,
    ``seed``, ``run_id``, ``tracker``.
    """

    def __init__(self, cfg: Any, run_dir: Path, tracker: Tracker) -> None:
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.output_root = output_root(cfg)
        self.cache_dir = self.output_root / "cache"
        self.seed = int(cfg.get("seed", 0) or 0)
        self.tracker = tracker
        self.run_id = tracker.run_id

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


def _close_parent_if_open(uri: str, run_id: str) -> None:
    """atexit: a sweep that died before ``on_multirun_end`` leaves no RUNNING parent."""
    try:
        client = _client(uri)
        if client.get_run(run_id).info.status == "RUNNING":
            client.set_tag(run_id, "rodexp.error", "the sweep ended before all jobs reported")
            client.set_terminated(run_id, "FAILED")
    except Exception:  # noqa: BLE001 - best effort at interpreter exit
        pass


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


class SweepCallback(_callback_base()):  # type: ignore[misc]
    """Hydra callback: one MLflow parent run per multirun, created before any job starts."""

    def __init__(self, **_: Any) -> None:
        pass

    def on_multirun_start(self, config: Any, **kwargs: Any) -> None:
        sweep_dir = Path(str(config.hydra.sweep.dir)).resolve()
        sweep_dir.mkdir(parents=True, exist_ok=True)
        root = output_root(config)
        uri = tracking_uri(root)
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
        n_failed = sum(s != "FINISHED" for s in statuses)
        client.set_tag(parent, "rodexp.n_jobs", len(statuses))
        client.set_tag(parent, "rodexp.n_failed", n_failed)
        LAST_SWEEP.update({"parent_run_id": parent, "n_jobs": len(statuses),
                           "n_failed": n_failed})
        if n_failed:
            print(f"[rodexp] sweep: {n_failed} of {len(statuses)} jobs did not finish "
                  f"(MLflow parent run {parent} marked FAILED)", file=sys.stderr, flush=True)
        try:
            self._summarize(config, client, parent, sweep_dir, children)
        finally:
            client.set_terminated(parent, "FINISHED" if n_failed == 0 else "FAILED")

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


def start_run(cfg: Any, run_dir: Path, hydra_cfg: Any | None) -> Tracker:
    """Create the MLflow run of one job and log its params, tags and config artifacts."""
    from omegaconf import OmegaConf

    root = output_root(cfg)
    uri = tracking_uri(root)
    client = _client(uri)
    exp_name = _experiment_name(cfg)
    exp_id = get_or_create_experiment(client, exp_name, root, uri)
    tags: dict[str, str] = {TAG_TASK: exp_name, TAG_KIND: "job", "rodexp.run_dir": str(run_dir)}
    run_name = exp_name
    if hydra_cfg is not None:
        overrides = list(hydra_cfg.overrides.task)
        tags[TAG_OVERRIDES] = " ".join(overrides)
        from hydra.types import RunMode

        if hydra_cfg.mode == RunMode.MULTIRUN:
            sweep_dir = Path(str(hydra_cfg.sweep.dir)).resolve()
            tags[TAG_SWEEP] = str(sweep_dir)
            tags[TAG_JOB] = str(hydra_cfg.job.num)
            parent = read_parent(sweep_dir)
            if parent:
                tags["mlflow.parentRunId"] = parent
                tags[TAG_SWEEP_ID] = parent
            run_name = f"{exp_name} #{hydra_cfg.job.num}" + (
                f" {' '.join(overrides)}" if overrides else ""
            )
    run = _retry(client.create_run, exp_id, run_name=run_name[:250], tags=tags)
    tracker = Tracker(uri, run.info.run_id, run_dir)
    tracker.log_params(params_from_config(cfg))
    cfg_path = Path(run_dir) / "config.yaml"
    cfg_path.parent.mkdir(parents=True, exist_ok=True)
    cfg_path.write_text(OmegaConf.to_yaml(cfg, resolve=True))
    tracker.log_artifact(cfg_path)
    hydra_dir = Path(run_dir) / ".hydra"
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
