"""One job's run: :class:`Tracker` (the local record plus the uploader), and its start."""

from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
import traceback
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rodexp.data import json_default
from rodexp.tracking.params import MAX_PARAM_KEY, MAX_PARAM_VALUE, params_from_config
from rodexp.tracking.store import (
    CREATE_FILE,
    PENDING_FILE,
    RUN_FILE,
    TAG_JOB,
    TAG_KIND,
    TAG_OVERRIDES,
    TAG_SWEEP,
    TAG_SWEEP_ID,
    TAG_TASK,
    announce_if_new,
    check_store,
    experiment_name,
    open_client,
    output_root,
    tracking_uri,
)
from rodexp.tracking.sweep import read_parent
from rodexp.tracking.uploader import Uploader

FINAL_FLUSH_S = 5.0  # terminate: how long to keep trying once the store stopped answering
INTERRUPT_FLUSH_S = 1.0  # terminate after Ctrl-C / SIGTERM: at most this long


def _finite(value: Any) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None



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
        run_id: str | None,
        run_dir: Path,
        flush_every_s: float = 2.0,
        flush_every_n: int = 500,
        experiment_id: str | None = None,
        name: str = "",
        sink: Any = None,
        create: Mapping[str, Any] | None = None,
    ) -> None:
        """``sink``: where the records go (:mod:`rodexp.tracking.sink`; default MLflow's
        client here). ``create``: the run is not created yet; the uploader creates it first
        (``run_id`` None, the keyword arguments of the sink's ``create_run``)."""
        from rodexp.tracking.sink import LocalSink

        self.uri = uri
        self.experiment_id = experiment_id
        self.name = name
        self.run_dir = Path(run_dir)
        self.client = sink if sink is not None else LocalSink(uri, open_client(uri))
        self.flush_every_s = flush_every_s
        self.flush_every_n = flush_every_n
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._jsonl = open(self.run_dir / "metrics.jsonl", "a", buffering=1)  # noqa: SIM115
        self._announce_lock = threading.Lock()
        self._announce = False  # print the run's line once it exists (announce())
        self._announced = False
        self._uploader = Uploader(self.client, uri, run_id, flush_every_s, flush_every_n,
                                  on_created=self._created, name=self.run_dir.name[-16:])
        if create is not None:
            self._uploader.put([("create", dict(create))], urgent=True)
        self._t0 = time.monotonic()
        self._last_step: tuple[int, float | None] | None = None
        self._n_steps = 0
        self._done = threading.Event()
        self._figures: list[tuple[Any, Path, str | None]] = []  # log_figure: not rendered yet
        every = float(os.environ.get("RODEXP_PROGRESS_S", "30") or 0)
        if every > 0:
            threading.Thread(target=self._progress, args=(every,), daemon=True,
                             name=f"rodexp-progress-{self.run_dir.name[-16:]}").start()

    # -- the run -------------------------------------------------------------------------
    @property
    def run_id(self) -> str | None:
        """The MLflow run's id; while the uploader is still creating the run (a job whose
        MLflow client is in the helper process), this waits for it. None when the store
        refused to create it (:attr:`create_error`)."""
        up = self._uploader
        if up.run_id is None and not up.created.is_set() and not up.stopped:
            up.wake()
            while not up.created.wait(0.05) and not up.stopped:
                pass
        return up.run_id

    @property
    def create_error(self) -> str:
        """Why the store did not create this run ('' when it did, or has not answered)."""
        return self._uploader.create_error

    def _created(self, experiment_id: str, run_id: str) -> None:
        """The uploader created the run: the run folder's ``mlflow_run.json``, the line."""
        self.experiment_id = experiment_id
        try:
            write_run_file(self.run_dir, run_id, experiment_id, self.uri)
        except OSError as exc:
            print(f"[rodexp] warning: cannot write {self.run_dir / RUN_FILE}: {exc}",
                  file=sys.stderr, flush=True)
        with self._announce_lock:
            if self._announce:
                self._print_run_line(run_id)

    def announce(self) -> None:
        """Print ``[rodexp] MLflow run <id> ...`` now if the run exists, else once it does
        (once either way)."""
        with self._announce_lock:
            self._announce = True
            run_id = self._uploader.run_id
            if run_id is not None:
                self._print_run_line(run_id)

    def _print_run_line(self, run_id: str) -> None:
        """Under ``_announce_lock``."""
        if self._announced:
            return
        self._announced = True
        print(f"[rodexp] MLflow run {run_id} (experiment {self.name!r}) at {self.uri}",
              flush=True)

    # -- metrics -------------------------------------------------------------------------
    def log_metric(self, key: str, value: Any, step: int | None = None) -> None:
        self.log_metrics({key: value}, step=step)

    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None) -> None:
        """Append one line to ``metrics.jsonl`` (the record), then queue the values."""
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
            new.append(("metric", (key, v, now_ms, int(step or 0))))
        self._jsonl.write(json.dumps(record) + "\n")
        self._uploader.put(new)
        if step is not None:
            self._n_steps += 1
            self._last_step = (int(step), record.get("T3") if "T3" in record else None)

    def flush(self, timeout_s: float | None = None) -> bool:
        """Wait until MLflow has every queued record: at most ``timeout_s``, and at most
        ``FINAL_FLUSH_S`` once the store stopped answering. True if it has them all."""
        self._render_figures()
        up = self._uploader
        up.wake()
        t0 = time.monotonic()
        while not up.idle() and not up.stopped:
            now = time.monotonic()
            if timeout_s is not None and now - t0 >= timeout_s:
                return False
            if up.down_since is not None and now - max(t0, up.down_since) >= FINAL_FLUSH_S:
                return False
            time.sleep(0.01)
        return up.idle()

    # -- params, tags, artifacts ---------------------------------------------------------
    def log_params(self, params: Mapping[str, Any]) -> None:
        items = [(str(k)[:MAX_PARAM_KEY], str(v)[:MAX_PARAM_VALUE]) for k, v in params.items()]
        if items:  # one record: MLflow's log_batch splits it into batches within its limits
            self._uploader.put([("params", items)])

    def set_tag(self, key: str, value: Any) -> None:
        self.set_tags({key: value})

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        self._uploader.put([("tags", [(str(k), str(v)[:5000]) for k, v in tags.items()])])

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
            path.write_text(json.dumps(obj, indent=2, default=json_default))
        self.log_artifact(path, str(Path(filename).parent) if "/" in filename else None)
        return path

    def log_text(self, text: str, filename: str) -> Path:
        path = self.run_dir / filename
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        self.log_artifact(path, str(Path(filename).parent) if "/" in filename else None)
        return path

    def log_figure(self, fig: Any, filename: str) -> Path:
        """Keep a matplotlib figure for ``<run dir>/<filename>`` (PNG, 110 dpi, tight box);
        return that path. The figure is rendered and sent after the run's results: by
        :meth:`flush` or :meth:`terminate`, after the task's summary metrics were recorded
        (so a slow or failing plot never delays or loses them), and not at all for a KILLED
        run. It leaves pyplot's list of open figures at once."""
        path = self.run_dir / filename
        try:
            import matplotlib.pyplot as plt

            plt.close(fig)  # the Figure itself stays renderable (its Agg canvas)
        except Exception:  # noqa: BLE001 - a figure made without pyplot
            pass
        self._figures.append((fig, path, str(Path(filename).parent) if "/" in filename
                              else None))
        return path

    def _render_figures(self) -> None:
        """Render the figures kept by :meth:`log_figure` and queue them; one that fails is
        reported (warning, tag ``rodexp.figure_error``) and does not change the run's status."""
        while self._figures:
            fig, path, artifact_path = self._figures.pop(0)
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                fig.savefig(path, dpi=110, bbox_inches="tight")
            except Exception as exc:  # noqa: BLE001 - a plot never fails the run
                text = f"{path.name}: {type(exc).__name__}: {exc}"[:500]
                print(f"[rodexp] warning: figure {text}", file=sys.stderr, flush=True)
                self.set_tag("rodexp.figure_error", text)
                continue
            self.log_artifact(path, artifact_path)

    # -- progress ------------------------------------------------------------------------
    def _progress(self, every: float) -> None:
        last_seen = -1
        up = self._uploader
        while not self._done.wait(every) and (not up.stopped or up.create_error):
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
        MLflow has everything. A run that the store never created (:attr:`create_error`, or
        interrupted before the helper process created it) keeps its record in the run folder
        only, and this says so."""
        if status != "KILLED":
            try:
                self._render_figures()
            except KeyboardInterrupt:  # Ctrl-C while plotting: the rest is not rendered
                self._figures.clear()
        self._figures.clear()
        self._done.set()
        if not self._jsonl.closed:
            self._jsonl.close()
        up = self._uploader
        # KILLED (Ctrl-C, SIGTERM: about 1 s to send): the status first, so that the run is
        # not left RUNNING when the rest does not make it (also a run the helper is still
        # creating); what is left then goes to the pending file
        up.put([("terminate", status)], urgent=True, first=status == "KILLED")
        t0 = time.monotonic()
        told = False
        try:
            while not up.idle() and not up.stopped:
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
        # a helper still creating the run is stopped at once (no run half made after the
        # job gave up on it: rodexp --recover creates it); one with a call in hand about
        # the run gets 0.5 s more
        self.client.close(wait_s=0.5 if up.run_id is not None else 0.0)
        if not left:
            return True
        self._write_pending(left, status)
        if up.run_id is None:
            why = up.create_error or ("interrupted before the store had created it"
                                      if status == "KILLED" else up.last_error
                                      or "no answer in time")
            print(f"[rodexp] warning: MLflow at {self.uri} did not create this job's run "
                  f"({why}); its record is kept in {self.run_dir}: `rodexp --recover "
                  f"{self.run_dir}` creates the run once the store takes it", file=sys.stderr,
                  flush=True)
            return False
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
                lines.append({"op": "params", "params": dict(rec[1])})
            elif kind == "tags":
                lines.append({"op": "tags", "tags": dict(rec[1])})
            elif kind == "artifact":
                lines.append({"op": "artifact", "local": rec[1], "artifact_path": rec[2]})
            elif kind == "terminate":
                lines.append({"op": "terminate", "status": rec[1]})
        if not any(x["op"] == "terminate" for x in lines):
            lines.append({"op": "terminate", "status": status})
        with open(self.run_dir / PENDING_FILE, "a") as f:
            for x in lines:
                f.write(json.dumps({"run_id": self.run_id, **x}) + "\n")


def run_name(task: str, overrides: list[str], job: int | None = None) -> str:
    """What the runs table shows: ``deform estimator=bfgs controller.H=8`` (a stand-alone
    run), ``deform #3 estimator=bfgs`` (job 3 of a sweep); at most 250 characters."""
    head = task if job is None else f"{task} #{job}"
    return (head + (" " + " ".join(overrides) if overrides else ""))[:250]



def write_run_file(run_dir: Path, run_id: str, experiment_id: str, uri: str) -> None:
    """``<run dir>/mlflow_run.json``: what ``rodexp --recover`` needs to find the run."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / RUN_FILE).write_text(json.dumps(
        {"run_id": run_id, "experiment_id": experiment_id, "tracking_uri": uri,
         "run_dir": str(run_dir)}, indent=2))


def start_run(cfg: Any, run_dir: Path, hydra_cfg: Any | None, sink: Any = None) -> Tracker:
    """Create the MLflow run of one job (after :func:`check_store`) and queue its params,
    tags and config artifacts; write ``<run dir>/mlflow_run.json`` (what ``--recover`` needs).

    ``sink``: a :class:`~rodexp.tracking.sink.ProcessSink` (MLflow's client in the helper
    process, started by the ``rodexp`` command): the run is then created by the uploader as
    its first record, while the job goes on (``mlflow_run.json`` is written and the run's
    line printed once it exists; a store that refuses to create it is reported at the end,
    :meth:`Tracker.terminate`). None: MLflow's client in this process, the run created here.
    """
    from omegaconf import OmegaConf

    from rodexp import environment
    from rodexp.tracking.sink import LocalSink

    root = output_root(cfg)
    uri = tracking_uri(root)
    announce_if_new(uri, check_store(uri))
    exp_name = experiment_name(cfg)
    if sink is None:
        sink = LocalSink(uri, open_client(uri))
    else:
        sink.bind(uri)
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
    create = {"experiment": exp_name, "root": str(root),
              "run_name": run_name(exp_name, overrides, job), "tags": tags}
    if isinstance(sink, LocalSink):
        exp_id, run_id = sink.create_run(**create)
        write_run_file(run_dir, run_id, exp_id, uri)
        tracker = Tracker(uri, run_id, run_dir, experiment_id=exp_id, name=exp_name, sink=sink)
    cfg_path = run_dir / "config.yaml"  # run_dir exists: environment.record made it
    cfg_path.write_text(OmegaConf.to_yaml(cfg, resolve=True))
    hydra_dir = run_dir / ".hydra"
    artifacts = [(str(cfg_path.resolve()), None), (str(env_dir.resolve()), "environment")]
    if hydra_dir.is_dir():
        artifacts.append((str(hydra_dir.resolve()), ".hydra"))
    if not isinstance(sink, LocalSink):  # created later: what --recover needs to create it
        (run_dir / CREATE_FILE).write_text(json.dumps(
            {"tracking_uri": uri, "create": create, "params": params,
             "artifacts": artifacts}, indent=2, default=str))
        tracker = Tracker(uri, None, run_dir, name=exp_name, sink=sink, create=create)
    tracker.log_params(params)
    for local, artifact_path in artifacts:
        tracker.log_artifact(local, artifact_path)
    return tracker


def failure_artifact(tracker: Tracker, exc: BaseException) -> None:
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    try:
        tracker.log_text(text, "error.txt")
        tracker.set_tag("rodexp.error", f"{type(exc).__name__}: {exc}"[:5000])
    except Exception:  # noqa: BLE001 - never hide the original error
        pass


