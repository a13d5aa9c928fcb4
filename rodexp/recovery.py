"""Recover a run that was killed without a chance to clean up (SIGKILL, power loss).

Every run writes its per-step metrics to ``<run dir>/metrics.jsonl`` as they happen (one
flushed line per ``log_metrics`` call) and sends them to MLflow in batches. A process killed
with SIGKILL loses at most the last unsent batch in MLflow and leaves the run RUNNING;
``recover(run_dir)`` uploads every line MLflow does not have yet and marks the run FAILED
(or another status you choose), so nothing that was completed is lost::

    rodexp --recover outputs/runs/2026-12-13/05-10-02-123456_deform
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from rodexp import tracking


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """Complete lines of a metrics.jsonl file (a torn last line is ignored)."""
    rows = []
    for line in Path(path).read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def find_run(run_dir: Path, uri: str | None = None) -> Any:
    client = tracking._client(uri or tracking.tracking_uri())
    run_dir = Path(run_dir).resolve()
    for exp in client.search_experiments():
        runs = client.search_runs(
            [exp.experiment_id], filter_string=f"tags.`rodexp.run_dir` = '{run_dir}'"
        )
        if runs:
            return runs[0]
    raise LookupError(f"no MLflow run has tag rodexp.run_dir = {run_dir} in {client.tracking_uri}")


def recover(run_dir: str | Path, uri: str | None = None, status: str = "FAILED") -> dict:
    """Upload the metrics MLflow lacks from ``metrics.jsonl`` and close the run.

    Returns {"run_id", "uploaded", "status"}. A run that already ended keeps its status.
    """
    from mlflow.entities import Metric

    run_dir = Path(run_dir).resolve()
    uri = uri or tracking.tracking_uri()
    client = tracking._client(uri)
    run = find_run(run_dir, uri)
    run_id = run.info.run_id
    rows = read_jsonl(run_dir / "metrics.jsonl")
    have: dict[str, set] = {}
    pending = []
    for row in rows:
        step = int(row.get("step", 0))
        ts = int(float(row.get("t", 0)) * 1000)
        for key, value in row.items():
            if key in ("t", "step") or not isinstance(value, (int, float)):
                continue
            if key not in have:
                have[key] = {m.step for m in client.get_metric_history(run_id, key)}
            if step not in have[key]:
                pending.append(Metric(key=key, value=float(value), timestamp=ts, step=step))
                have[key].add(step)
    for i in range(0, len(pending), tracking.MAX_BATCH_METRICS):
        client.log_batch(run_id, metrics=pending[i : i + tracking.MAX_BATCH_METRICS])
    final = client.get_run(run_id).info.status
    if final == "RUNNING":
        client.set_tag(run_id, "rodexp.recovered", "true")
        client.set_terminated(run_id, status)
        final = status
    return {"run_id": run_id, "uploaded": len(pending), "status": final}
