"""The tracking package's own promises: figures after the results, a new store announced,
MLflow's limits and batching used as MLflow defines them."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
from mlflow.tracking import MlflowClient  # noqa: E402
from mlflow.utils import validation  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from rodexp import tracking  # noqa: E402


def _cfg(outputs):
    return OmegaConf.create({"task": {"name": "unit"}, "seed": 0,
                             "paths": {"output_root": str(outputs)}})


def test_limits_are_mlflows():
    assert tracking.MAX_PARAM_VALUE == validation.MAX_PARAM_VAL_LENGTH
    assert tracking.MAX_PARAM_KEY == validation.MAX_ENTITY_KEY_LENGTH
    assert tracking.MAX_BATCH_METRICS == validation.MAX_METRICS_PER_BATCH


def test_figures_are_rendered_after_the_results(outputs, tmp_path, capsys):
    tr = tracking.start_run(_cfg(outputs), tmp_path / "run", None)
    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    path = tr.log_figure(fig, "plots/line.png")
    assert plt.get_fignums() == []  # left pyplot at once
    assert not path.exists()  # not rendered while the task runs
    bad, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])

    def broken(*args, **kwargs):
        raise RuntimeError("no renderer")

    bad.savefig = broken
    tr.log_figure(bad, "plots/bad.png")
    tr.log_metrics({"steps": 29.0})  # the task's summary: recorded before any figure
    assert tr.terminate("FINISHED") is True
    assert path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "figure bad.png: RuntimeError: no renderer" in capsys.readouterr().err
    client = MlflowClient(tracking.tracking_uri(outputs))
    run = client.get_run(tr.run_id)
    assert run.info.status == "FINISHED"  # a failing plot does not fail the run
    assert run.data.metrics["steps"] == 29.0
    assert run.data.tags["rodexp.figure_error"].startswith("bad.png: RuntimeError")
    assert [a.path for a in client.list_artifacts(tr.run_id, "plots")] == ["plots/line.png"]


def test_a_killed_run_renders_no_figure(outputs, tmp_path):
    tr = tracking.start_run(_cfg(outputs), tmp_path / "run", None)
    fig, ax = plt.subplots()
    ax.plot([0, 1])
    path = tr.log_figure(fig, "plots/line.png")
    tr.terminate("KILLED")
    assert not path.exists()


def test_flush_renders_kept_figures(outputs, tmp_path):
    tr = tracking.start_run(_cfg(outputs), tmp_path / "run", None)
    fig, ax = plt.subplots()
    ax.plot([0, 1])
    path = tr.log_figure(fig, "line.png")
    assert tr.flush(timeout_s=60) is True and path.is_file()
    client = MlflowClient(tracking.tracking_uri(outputs))
    assert "line.png" in [a.path for a in client.list_artifacts(tr.run_id)]
    tr.terminate("FINISHED")


def test_a_new_store_is_announced_once(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    # no schema template (tests/test_store_template.py): MLflow creates the store itself
    monkeypatch.setenv("RODEXP_SCHEMA_DIR", str(tmp_path / "no-templates"))
    uri = tracking.tracking_uri(tmp_path / "out")
    assert tracking.check_store(uri) is True  # no MLflow schema yet
    tracking.announce_if_new(uri, True)
    assert capsys.readouterr().out.count("creating the MLflow store") == 1
    MlflowClient(uri).search_experiments()  # MLflow creates its tables
    assert tracking.check_store(uri) is False
    tracking.announce_if_new(uri, False)
    assert capsys.readouterr().out == ""


def test_many_params_go_in_one_record_and_arrive(outputs, tmp_path):
    tr = tracking.start_run(_cfg(outputs), tmp_path / "run", None)
    tr.log_params({f"p{i}": i for i in range(345)})  # > MLflow's 100 per request
    tr.terminate("FINISHED")
    params = MlflowClient(tracking.tracking_uri(outputs)).get_run(tr.run_id).data.params
    assert all(params[f"p{i}"] == str(i) for i in range(345))
