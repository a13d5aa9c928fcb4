"""Recover a run, or a whole sweep, that MLflow did not hear the end of.

Every run writes its per-step metrics to ``<run dir>/metrics.jsonl`` as they happen (one
flushed line per ``log_metrics`` call) and sends them, with its params, tags, artifacts and
final status, to MLflow from a background thread (:mod:`rodexp.tracking`). What can be left
behind:

* a run killed with SIGKILL or by a power cut: MLflow lacks the last unsent records and
  shows the run RUNNING;
* a run whose tracking store stopped answering: what it did not send is listed in
  ``<run dir>/mlflow_pending.jsonl`` (params, tags, artifacts, the final status), the
  metrics are in ``metrics.jsonl``;
* a sweep killed with SIGKILL: its parent run stays RUNNING, and so may its jobs;
* a stand-alone job whose MLflow helper process had not created its run yet (killed in its
  first seconds, or a store that refused or did not answer then): there is no run at all,
  and ``<run dir>/mlflow_create.json`` says how to create it (its tags, params and first
  artifacts).

``recover(path)`` puts all of it into MLflow::

    rodexp --recover outputs/runs/2026-12-13/05-10-02-123456_deform
    rodexp --recover outputs/multirun/2026-12-13/05-10-02-123456      # a sweep folder

For a run folder: every metric value MLflow does not have yet is uploaded, the pending
records are sent (artifacts that still exist on disk), and a run still RUNNING is closed with
the status it recorded (KILLED after Ctrl-C) or FAILED, tagged ``rodexp.recovered``. For a
sweep folder (``mlflow_parent.json``): every job folder is recovered, then the parent is
closed FAILED with its ``rodexp.n_jobs`` / ``rodexp.n_failed`` tags. Running it again
uploads nothing twice.

The run is found by ``<run dir>/mlflow_run.json`` (written when the run starts, with the
tracking URI it used), or for older folders by the tag ``rodexp.run_dir`` (folder names with
quotes included); failing both, it is created from ``mlflow_create.json``, and the params
and first artifacts recorded there that the run lacks are sent. The store is checked first
(:func:`rodexp.tracking.check_store`), so an unreachable one fails within seconds, naming the
URI.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from rodexp import tracking
from rodexp.interfaces import RodexpError


class RecoveryError(RodexpError):
    """A folder that is missing, not a run or sweep folder, or whose run MLflow lacks."""


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """Complete lines of a metrics.jsonl file (a torn last line is ignored)."""
    rows = []
    path = Path(path)
    if not path.is_file():
        return rows
    for line in path.read_text(errors="replace").splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict):
            rows.append(row)
    return rows


def _filter_value(value: str) -> str | None:
    """``value`` quoted for an MLflow filter string (None if it holds both kinds of quote)."""
    if "'" not in value:
        return f"'{value}'"
    if '"' not in value:
        return f'"{value}"'
    return None


def _run_file(run_dir: Path) -> dict[str, Any]:
    path = run_dir / tracking.RUN_FILE
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise RecoveryError(f"{path}: not valid JSON ({exc})") from None
    return data if isinstance(data, dict) else {}


def _uri_for(run_dir: Path, uri: str | None) -> str:
    """The store of a run folder: ``uri`` if given, else the one its run was created in
    (``mlflow_run.json``; a SQLite file that no longer exists there is skipped), else the
    current default (``MLFLOW_TRACKING_URI`` or ``outputs/mlflow.db``)."""
    if uri:
        return uri
    recorded = _run_file(run_dir).get("tracking_uri") or _created_in(run_dir)
    if recorded:
        path = tracking.sqlite_path(recorded)
        if path is None or Path(path).is_file():
            return str(recorded)
    return tracking.tracking_uri()


def _created_in(run_dir: Path) -> str | None:
    """The store named by a run folder's creation record (``mlflow_create.json``), if any."""
    try:
        saved = _create_record(run_dir)
    except (RecoveryError, OSError):  # recover_run names the problem
        return None
    return saved.get("tracking_uri") if saved is not None else None


def find_run(run_dir: Path, uri: str | None = None) -> Any:
    """The MLflow run of ``run_dir``: by ``mlflow_run.json``, else by its ``rodexp.run_dir``
    tag. RecoveryError if the store has none."""
    run_dir = Path(run_dir).resolve()
    uri = _uri_for(run_dir, uri)
    client = tracking.open_client(uri)
    run_id = _run_file(run_dir).get("run_id")
    if run_id:
        try:
            return client.get_run(run_id)
        except Exception as exc:  # noqa: BLE001 - not in this store
            raise RecoveryError(
                f"{run_dir}: its run {run_id} (mlflow_run.json) is not in the tracking store "
                f"{uri} ({type(exc).__name__}); set MLFLOW_TRACKING_URI to the store it was "
                "created in") from None
    text = str(run_dir)
    quoted = _filter_value(text)
    for exp in client.search_experiments():
        if quoted is not None:
            runs = client.search_runs([exp.experiment_id],
                                      filter_string=f"tags.`rodexp.run_dir` = {quoted}")
        else:  # both quote characters: search the part before them, compare here
            head = text[: min(text.index("'"), text.index('"'))]
            runs = [r for r in client.search_runs(
                [exp.experiment_id], filter_string=f"tags.`rodexp.run_dir` LIKE '{head}%'",
                max_results=50000) if r.data.tags.get("rodexp.run_dir") == text]
        if runs:
            return runs[0]
    raise RecoveryError(f"no MLflow run has tag rodexp.run_dir = {run_dir} in {uri}")


def _create_record(run_dir: Path) -> dict[str, Any] | None:
    """``mlflow_create.json`` of a job whose run the MLflow helper process created (or was
    to create), or None."""
    path = run_dir / tracking.CREATE_FILE
    if not path.is_file():
        return None
    try:
        saved = json.loads(path.read_text())
        saved["create"]["experiment"]  # noqa: B018 - the part create_run needs
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise RecoveryError(f"{path}: not a run's creation record ({exc})") from None
    return saved


def _create_run(run_dir: Path, uri: str, client: Any, saved: dict[str, Any]) -> Any:
    """Create the run of a job whose helper process never did (killed, or the store refused
    or did not answer then) from its creation record; write ``mlflow_run.json``."""
    from rodexp.tracking.sink import LocalSink

    exp_id, run_id = LocalSink(uri, client).create_run(**saved["create"])
    tracking.write_run_file(run_dir, run_id, exp_id, uri)
    return client.get_run(run_id)


def _send_first_records(client: Any, run_id: str, saved: dict[str, Any],
                        pending: set[str]) -> int:
    """The params and first artifacts (config.yaml, environment/, .hydra/) of a creation
    record that the run lacks and the pending file does not list (``pending``: its artifacts'
    local paths); how many were sent."""
    from mlflow.entities import Param

    n = 0
    have = client.get_run(run_id).data.params
    new = [Param(str(k), str(v)) for k, v in (saved.get("params") or {}).items()
           if str(k) not in have]
    if new:
        client.log_batch(run_id, params=new)
        n += 1
    present = {a.path for a in client.list_artifacts(run_id)}
    for local, artifact_path in saved.get("artifacts") or []:
        where = artifact_path or Path(local).name
        if where in present or str(local) in pending:
            continue
        if Path(local).is_dir():
            client.log_artifacts(run_id, local, artifact_path)
        elif Path(local).is_file():
            client.log_artifact(run_id, local, artifact_path)
        else:
            continue
        n += 1
    return n


def _classify(path: Path) -> str:
    if not path.exists():
        raise RecoveryError(f"no such folder: {path}")
    if not path.is_dir():
        raise RecoveryError(f"{path} is a file; give a run folder (it holds metrics.jsonl) or "
                            f"a sweep folder (it holds {tracking.PARENT_FILE})")
    if (path / tracking.PARENT_FILE).is_file():
        return "sweep"
    if (path / tracking.RUN_FILE).is_file() or (path / "metrics.jsonl").is_file():
        return "run"
    raise RecoveryError(
        f"{path} is neither a run folder (no metrics.jsonl or {tracking.RUN_FILE}) nor a sweep "
        f"folder (no {tracking.PARENT_FILE}); rodexp prints a run's folder when it starts "
        "(outputs/runs/<date>/<time>_<task>, or outputs/multirun/<date>/<time> for a sweep)")


def recover(path: str | Path, uri: str | None = None, status: str = "FAILED") -> dict:
    """Recover a run folder or a sweep folder (module docstring).

    Returns ``{"run_id", "uploaded", "status", ...}`` for a run, ``{"parent_run_id",
    "status", "jobs": [...]}`` for a sweep. A run that already ended keeps its status."""
    path = Path(path).expanduser().resolve()
    if _classify(path) == "sweep":
        return recover_sweep(path, uri, status)
    return recover_run(path, uri, status)


def recover_run(run_dir: str | Path, uri: str | None = None, status: str = "FAILED") -> dict:
    """Upload the metrics MLflow lacks from ``metrics.jsonl``, send the pending records of
    ``mlflow_pending.jsonl`` and close the run (see the module docstring)."""
    from mlflow.entities import Metric, Param, RunTag

    run_dir = Path(run_dir).resolve()
    uri = _uri_for(run_dir, uri)
    tracking.check_store(uri)
    client = tracking.open_client(uri)
    saved = _create_record(run_dir)
    try:
        run = find_run(run_dir, uri)
    except RecoveryError:
        if saved is None:
            raise
        run = _create_run(run_dir, uri, client, saved)
    run_id = run.info.run_id
    journal = run_dir / tracking.PENDING_FILE
    listed = {str(r.get("local")) for r in read_jsonl(journal) if r.get("op") == "artifact"}
    n_first = _send_first_records(client, run_id, saved, listed) if saved is not None else 0
    rows = read_jsonl(run_dir / "metrics.jsonl")
    have: dict[str, set] = {}
    pending = []
    for row in rows:
        step = int(row.get("step", 0) or 0)
        ts = int(float(row.get("t", 0) or 0) * 1000)
        for key, value in row.items():
            if key in ("t", "step") or isinstance(value, bool) or \
                    not isinstance(value, (int, float)):
                continue
            if key not in have:
                have[key] = {m.step for m in client.get_metric_history(run_id, key)}
            if step not in have[key]:
                pending.append(Metric(key=key, value=float(value), timestamp=ts, step=step))
                have[key].add(step)
    if pending:  # MLflow's log_batch sends them in batches within its limits
        client.log_batch(run_id, metrics=pending)
    # the records the run could not send (tracking.Tracker.terminate wrote them)
    recorded_status, n_records, missing = None, 0, []
    for rec in read_jsonl(journal):
        op = rec.get("op")
        if rec.get("run_id") not in (None, run_id):
            continue
        if op == "params":
            have_params = client.get_run(run_id).data.params
            new = [Param(k, str(v)) for k, v in rec["params"].items() if k not in have_params]
            if new:
                client.log_batch(run_id, params=new)
        elif op == "tags":
            client.log_batch(run_id, tags=[RunTag(k, str(v)) for k, v in rec["tags"].items()])
        elif op == "artifact":
            local = Path(rec["local"])
            if not local.exists():
                missing.append(str(local))
                continue
            if local.is_dir():
                client.log_artifacts(run_id, str(local), rec.get("artifact_path"))
            else:
                client.log_artifact(run_id, str(local), rec.get("artifact_path"))
        elif op == "terminate":
            recorded_status = rec.get("status")
            continue
        else:
            continue
        n_records += 1
    final = client.get_run(run_id).info.status
    if final == "RUNNING":
        client.set_tag(run_id, "rodexp.recovered", "true")
        final = recorded_status or status
        client.set_terminated(run_id, final)
    if journal.is_file():
        journal.rename(journal.with_name(journal.name + ".done"))
    out = {"run_id": run_id, "uploaded": len(pending), "records": n_records + n_first,
           "status": final}
    if missing:
        out["missing_artifacts"] = missing
    return out


def recover_sweep(sweep_dir: str | Path, uri: str | None = None,
                  status: str = "FAILED") -> dict:
    """Recover every job folder of a sweep, then close its parent run if it is RUNNING."""
    sweep_dir = Path(sweep_dir).resolve()
    try:
        parent_info = json.loads((sweep_dir / tracking.PARENT_FILE).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise RecoveryError(f"{sweep_dir / tracking.PARENT_FILE}: unreadable ({exc})") from None
    parent = parent_info.get("run_id")
    uri = uri or parent_info.get("tracking_uri") or tracking.tracking_uri()
    if tracking.sqlite_path(uri) and not Path(tracking.sqlite_path(uri)).is_file():
        uri = tracking.tracking_uri()
    tracking.check_store(uri)
    client = tracking.open_client(uri)
    jobs, statuses = [], []
    for sub in sorted((p for p in sweep_dir.iterdir() if p.is_dir()),
                      key=lambda p: (not p.name.isdigit(), int(p.name) if p.name.isdigit()
                                     else 0, p.name)):
        if (sub / tracking.CONFIG_ERROR_FILE).is_file():
            jobs.append({"job": sub.name, "status": "CONFIG_ERROR"})
            statuses.append("CONFIG_ERROR")
            continue
        if not ((sub / tracking.RUN_FILE).is_file() or (sub / "metrics.jsonl").is_file()):
            continue
        try:
            res = recover_run(sub, uri, status)
        except RecoveryError as exc:
            res = {"status": "MISSING", "error": str(exc)}
        jobs.append({"job": sub.name, **res})
        statuses.append(res["status"])
    try:
        final = client.get_run(parent).info.status
    except Exception as exc:  # noqa: BLE001
        raise RecoveryError(f"{sweep_dir}: its parent run {parent} is not in {uri} "
                            f"({type(exc).__name__})") from None
    n_failed = sum(s != "FINISHED" for s in statuses)
    if final == "RUNNING":
        client.set_tag(parent, "rodexp.n_jobs", len(statuses))
        client.set_tag(parent, "rodexp.n_failed", n_failed)
        client.set_tag(parent, "rodexp.recovered", "true")
        client.set_tag(parent, "rodexp.error", "the sweep ended without closing its parent run "
                                               "(recovered)")
        final = "FAILED"
        client.set_terminated(parent, final)
    return {"parent_run_id": parent, "status": final, "n_jobs": len(statuses),
            "n_failed": n_failed, "jobs": jobs}
