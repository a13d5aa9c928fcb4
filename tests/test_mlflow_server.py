"""rodexp against a real MLflow tracking server (``mlflow server`` in a subprocess)."""

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from rodexp import tracking


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def mlflow_server(tmp_path, mlflow_db_template):
    """``mlflow server`` on 127.0.0.1:<free port>, SQLite backend (a copy of the migrated
    template: no schema migrations at start-up) and proxied artifacts; killed at teardown."""
    db = tmp_path / "server" / "mlflow.db"
    db.parent.mkdir()
    shutil.copy(mlflow_db_template, db)
    port = _free_port()
    log = open(tmp_path / "server" / "server.log", "w")  # noqa: SIM115 - closed below
    mlflow_bin = Path(sys.executable).parent / "mlflow"
    cmd = [str(mlflow_bin) if mlflow_bin.exists() else "mlflow", "server",
           "--host", "127.0.0.1", "--port", str(port), "--workers", "1",
           "--backend-store-uri", "sqlite:///" + str(db),
           "--artifacts-destination", str(tmp_path / "server" / "artifacts")]
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90
        while True:
            if proc.poll() is not None:
                text = (tmp_path / "server" / "server.log").read_text()[-3000:]
                raise RuntimeError(f"mlflow server exited: {text}")
            try:
                with urllib.request.urlopen(url + "/health", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise TimeoutError("mlflow server did not answer /health within 90 s")
            time.sleep(0.5)
        yield url
    finally:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        log.close()


@pytest.mark.slow
def test_multirun_against_a_tracking_server(mlflow_server, tmp_path):
    outputs = tmp_path / "outputs"
    outputs.mkdir()
    env = dict(os.environ, RODEXP_OUTPUT_DIR=str(outputs), MLFLOW_TRACKING_URI=mlflow_server)
    proc = subprocess.run(
        [sys.executable, "-m", "rodexp", "-m", "seed=0,1", "task.n_targets=1"],
        capture_output=True, text=True, env=env, timeout=300, cwd=str(tmp_path))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert not (outputs / "mlflow.db").exists()  # nothing went to the local default store
    client = MlflowClient(tracking_uri=mlflow_server)
    exp = client.get_experiment_by_name("deform")
    runs = client.search_runs([exp.experiment_id])
    parents = [r for r in runs if r.data.tags.get(tracking.TAG_KIND) == "sweep"]
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    pid = parents[0].info.run_id
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == pid]
    assert len(children) == 2
    assert all(r.info.status == "FINISHED" for r in children)
    assert {r.data.params["seed"] for r in children} == {"0", "1"}
    assert {r.data.tags[tracking.TAG_SWEEP_ID] for r in children} == {pid}
    for r in children:
        assert r.data.metrics["converged"] == 1.0
        assert r.info.artifact_uri.startswith("mlflow-artifacts:")  # proxied by the server
        hist = client.get_metric_history(r.info.run_id, "T3")
        assert len(hist) == int(r.data.metrics["steps"])
        local = client.download_artifacts(r.info.run_id, "config.yaml", str(tmp_path))
        assert "name: deform" in Path(local).read_text()
    assert "summary.md" in {a.path for a in client.list_artifacts(pid)}
    # the report reads the same server
    proc = subprocess.run([sys.executable, "-m", "rodexp", "task=report",
                           "task.experiments=[deform]"],
                          capture_output=True, text=True, env=env, timeout=300, cwd=str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-4000:]
    rep = client.search_runs([client.get_experiment_by_name("report").experiment_id])[0]
    assert "report/table2.csv" in {a.path for a in client.list_artifacts(rep.info.run_id,
                                                                         "report")}
