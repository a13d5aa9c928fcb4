"""Durability: SIGKILL keeps every completed step (local file + recovery), SIGINT ends a run
cleanly as KILLED with its data."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from rodexp import recovery


def _start(outputs, *args):
    env = dict(os.environ, RODEXP_OUTPUT_DIR=str(outputs),
               MLFLOW_TRACKING_URI="sqlite:///" + str(outputs / "mlflow.db"))
    return subprocess.Popen(
        [sys.executable, "-m", "rodexp", *args], stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, env=env, cwd=str(outputs.parent),
    )


def _wait_for_steps(proc, n_lines, timeout=120):
    """Read the run folder from the output, then wait until metrics.jsonl has n_lines."""
    run_dir = None
    t0 = time.monotonic()
    while run_dir is None:
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            raise AssertionError("rodexp ended before printing its run folder")
        m = re.search(r"run folder (\S+)", line)
        if m:
            run_dir = Path(m.group(1))
        assert time.monotonic() - t0 < timeout
    path = run_dir / "metrics.jsonl"
    while not path.exists() or path.read_text().count('"T2"') < n_lines:
        assert proc.poll() is None, "run ended before it was interrupted"
        assert time.monotonic() - t0 < timeout, "no steps logged in time"
        time.sleep(0.05)
    return run_dir


# a long run that logs T2 every step: the Jacobian validation circle, many times round
ARGS = ["task=validate_jacobian", "task.revolutions=200", "task.plots=false",
        "task.fit.samples=300"]


@pytest.mark.slow
def test_sigkill_keeps_every_completed_step(outputs):
    proc = _start(outputs, *ARGS)
    try:
        run_dir = _wait_for_steps(proc, 400)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    rows = recovery.read_jsonl(run_dir / "metrics.jsonl")
    steps = [r["step"] for r in rows if "T2" in r]
    assert len(steps) >= 400 and steps == list(range(1, len(steps) + 1))
    result = recovery.recover(run_dir)
    assert result["status"] == "FAILED"
    client = MlflowClient("sqlite:///" + str(outputs / "mlflow.db"))
    hist = client.get_metric_history(result["run_id"], "T2")
    assert sorted(h.step for h in hist) == steps  # every completed step is in MLflow now
    assert client.get_run(result["run_id"]).data.tags["rodexp.recovered"] == "true"
    again = recovery.recover(run_dir)
    assert again["uploaded"] == 0 and again["status"] == "FAILED"


@pytest.mark.slow
def test_sigint_marks_run_killed_and_keeps_data(outputs):
    proc = _start(outputs, *ARGS)
    try:
        run_dir = _wait_for_steps(proc, 100)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0
    run = recovery.find_run(run_dir, "sqlite:///" + str(outputs / "mlflow.db"))
    assert run.info.status == "KILLED"
    client = MlflowClient("sqlite:///" + str(outputs / "mlflow.db"))
    n_local = sum(1 for r in recovery.read_jsonl(run_dir / "metrics.jsonl") if "T2" in r)
    n_mlflow = len({h.step for h in client.get_metric_history(run.info.run_id, "T2")})
    # every step in the local file reached MLflow, but for at most the one being written at
    # the instant of the interrupt (between the file write and the queue append)
    assert n_local >= 100 and n_local - 1 <= n_mlflow <= n_local, (n_local, n_mlflow)
    assert json.loads((run_dir / "metrics.jsonl").read_text().splitlines()[0])["step"] == 1
