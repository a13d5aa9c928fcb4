"""Tracking helpers: params within MLflow's limits, buffered metrics, local mirror, status."""

import json

import numpy as np
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from rodexp import tracking


def test_flatten_and_params_limits():
    cfg = OmegaConf.create({"a": {"b": 1, "c": {"d": "x"}}, "long": "y" * 7000, "lst": [1, 2]})
    params = tracking.params_from_config(cfg)
    assert params["a.b"] == "1" and params["a.c.d"] == "x" and params["lst"] == "[1, 2]"
    assert len(params["long"]) <= tracking.MAX_PARAM_VALUE
    assert params["long"].endswith("[truncated]")


def test_default_uri_is_sqlite_under_outputs(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    uri = tracking.tracking_uri(tmp_path / "outputs")
    assert uri == "sqlite:///" + str((tmp_path / "outputs" / "mlflow.db").resolve())
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:5999")
    assert tracking.tracking_uri(tmp_path) == "http://127.0.0.1:5999"


def test_tracker_buffers_mirrors_and_terminates(outputs, tmp_path):
    cfg = OmegaConf.create({"task": {"name": "unit"}, "seed": 3,
                            "paths": {"output_root": str(outputs)}})
    run_dir = tmp_path / "run"
    tr = tracking.start_run(cfg, run_dir, None)
    for k in range(250):  # more than one batch, fewer than the flush threshold per metric
        tr.log_metrics({"T3": 1.0 / (k + 1), "bad": float("nan")}, step=k)
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 250  # written as it happens, before any MLflow flush
    assert json.loads(lines[10])["step"] == 10 and json.loads(lines[10])["bad"] == "nan"
    tr.terminate("FINISHED")
    client = MlflowClient(tracking.tracking_uri(outputs))
    hist = client.get_metric_history(tr.run_id, "T3")
    assert [h.step for h in hist] == list(range(250))
    np.testing.assert_allclose([h.value for h in hist], 1.0 / (np.arange(250) + 1))
    run = client.get_run(tr.run_id)
    assert run.info.status == "FINISHED"
    assert run.data.params["seed"] == "3"
    assert "config.yaml" in {a.path for a in client.list_artifacts(tr.run_id)}
