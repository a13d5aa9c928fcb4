"""Sweep hygiene: every job tagged with its sweep, reruns never mix, a failed job does not stop
the others and shows as FAILED, the parent run is always closed; the Optuna tuning preset."""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from rodexp import tracking


def _rodexp(args, outputs, extra_env=None, timeout=300):
    env = dict(os.environ)
    env["RODEXP_OUTPUT_DIR"] = str(outputs)
    env["MLFLOW_TRACKING_URI"] = "sqlite:///" + str(outputs / "mlflow.db")
    env.update(extra_env or {})
    return subprocess.run([sys.executable, "-m", "rodexp", *args], capture_output=True,
                          text=True, env=env, timeout=timeout, cwd=str(outputs.parent))


def _all_runs(client):
    ids = [e.experiment_id for e in client.search_experiments()]
    return client.search_runs(ids, max_results=1000)


def _fake_sweep(outputs, sweep_dir, n_jobs, statuses=None):
    """What SweepCallback + rodexp.cli do for one multirun, without Hydra (fast)."""
    from hydra.types import RunMode

    cfg = OmegaConf.create({
        "task": {"name": "deform"}, "paths": {"output_root": str(outputs)},
        "hydra": {"sweep": {"dir": str(sweep_dir)}, "overrides": {"task": ["seed=0,1"]}},
    })
    cb = tracking.SweepCallback()
    cb.on_multirun_start(cfg)
    runs = []
    for j in range(n_jobs):
        hc = SimpleNamespace(overrides=SimpleNamespace(task=[f"seed={j}"]),
                             mode=RunMode.MULTIRUN, sweep=SimpleNamespace(dir=str(sweep_dir)),
                             job=SimpleNamespace(num=j))
        job_cfg = OmegaConf.create({"task": {"name": "deform"}, "seed": j,
                                    "estimator": {"name": "r1"},
                                    "paths": {"output_root": str(outputs)}})
        tr = tracking.start_run(job_cfg, Path(sweep_dir) / str(j), hc)
        tr.log_metrics({"steps": 10.0 + j, "steps_median_converged": 10.0 + j,
                        "success_rate": 1.0, "n_targets": 1.0})
        tr.terminate((statuses or {}).get(j, "FINISHED"))
        runs.append(tr.run_id)
    cb.on_multirun_end(cfg)
    return tracking.read_parent(sweep_dir), runs


def test_rerun_into_same_sweep_dir_gets_a_new_parent_and_report_picks_newest(outputs):
    from rodexp.plugins.tasks.report import ReportConfig, select_runs

    sweep_dir = outputs / "multirun" / "fixed"
    p1, jobs1 = _fake_sweep(outputs, sweep_dir, 2)
    p2, jobs2 = _fake_sweep(outputs, sweep_dir, 3, statuses={1: "FAILED"})
    assert p1 != p2
    client = MlflowClient(tracking.tracking_uri(outputs))
    for parent, jobs in ((p1, jobs1), (p2, jobs2)):
        for j, run_id in enumerate(jobs):
            tags = client.get_run(run_id).data.tags
            assert tags["mlflow.parentRunId"] == parent
            assert tags[tracking.TAG_SWEEP_ID] == parent
            assert tags[tracking.TAG_JOB] == str(j)
            assert tags[tracking.TAG_OVERRIDES] == f"seed={j}"
            assert tags[tracking.TAG_SWEEP] == str(sweep_dir.resolve())
    first, second = client.get_run(p1), client.get_run(p2)
    assert first.info.status == "FINISHED" and first.data.tags["rodexp.n_failed"] == "0"
    assert second.info.status == "FAILED" and second.data.tags["rodexp.n_failed"] == "1"
    assert second.data.tags[tracking.TAG_SWEEP_ID] == p2
    # the report's default picks the newest sweep, only FINISHED jobs in the tables
    sel = select_runs(client, ReportConfig(experiments=["deform"]))["deform"]
    assert [r.info.run_id for r in sel.runs] == [jobs2[0], jobs2[2]]
    assert [r.info.run_id for r in sel.skipped] == [jobs2[1]]
    # an older sweep by its folder's parent file is gone (overwritten); by parent id it works
    old = select_runs(client, ReportConfig(experiments=["deform"], parent_run_ids=[p1]))
    assert [r.info.run_id for r in old["deform"].runs] == jobs1
    tagged = select_runs(client, ReportConfig(
        experiments=["deform"], filter=f"tags.rodexp.sweep_id = '{p1}'"))
    assert sorted(r.info.run_id for r in tagged["deform"].runs) == sorted(jobs1)


def test_parent_left_open_is_closed_at_exit(outputs):
    """A sweep that dies before on_multirun_end (Hydra re-raises a job's error after the
    batch, before the callback) leaves no RUNNING parent: the atexit hook closes it."""
    client = MlflowClient(tracking.tracking_uri(outputs))
    exp = tracking.get_or_create_experiment(client, "deform", outputs,
                                            tracking.tracking_uri(outputs))
    run = client.create_run(exp)
    tracking._close_parent_if_open(tracking.tracking_uri(outputs), run.info.run_id)
    assert client.get_run(run.info.run_id).info.status == "FAILED"


@pytest.mark.slow
@pytest.mark.parametrize("launcher", [[], ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"]],
                         ids=["basic", "joblib"])
def test_failed_job_does_not_stop_the_sweep(outputs, fixture_site, launcher):
    proc = _rodexp(["-m", "task=fixture_fail,deform", *launcher], outputs,
                   extra_env={"PYTHONPATH": str(fixture_site)})
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "fixture task failed on purpose" in proc.stderr
    client = MlflowClient(tracking.tracking_uri(outputs))
    runs = _all_runs(client)
    parents = [r for r in runs if r.data.tags.get(tracking.TAG_KIND) == "sweep"]
    assert len(parents) == 1
    parent = parents[0]
    assert parent.info.status == "FAILED", parent.data.tags
    assert parent.data.tags["rodexp.n_jobs"] == "2" and parent.data.tags["rodexp.n_failed"] == "1"
    children = {r.data.tags[tracking.TAG_TASK]: r for r in runs
                if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id}
    assert set(children) == {"fixture_fail", "deform"}
    assert children["fixture_fail"].info.status == "FAILED"
    assert "RuntimeError" in children["fixture_fail"].data.tags["rodexp.error"]
    assert children["deform"].info.status == "FINISHED"
    assert children["deform"].data.metrics["converged"] == 1.0
    for job, r in zip(("0", "1"), (children["fixture_fail"], children["deform"]), strict=True):
        assert r.data.tags[tracking.TAG_SWEEP_ID] == parent.info.run_id
        assert r.data.tags[tracking.TAG_JOB] == job
        assert r.data.tags[tracking.TAG_OVERRIDES].startswith("task=")


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("hydra_plugins.hydra_optuna_sweeper") is None,
                    reason="hydra-optuna-sweeper not installed")
def test_tune_mpc_optuna_runs_tiny(outputs):
    proc = _rodexp(["-m", "+experiment=tune_mpc", "features=pca", "task.n_targets=1",
                    "hydra.sweeper.n_trials=3", "hydra.sweeper.n_jobs=1",
                    "task.servo.max_steps=100",
                    "hydra.sweeper.sampler.n_startup_trials=2"], outputs)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    client = MlflowClient(tracking.tracking_uri(outputs))
    exp = client.get_experiment_by_name("deform")
    parents = client.search_runs([exp.experiment_id], "tags.rodexp.run_kind = 'sweep'",
                                 order_by=["attributes.start_time DESC"], max_results=1)
    parent = parents[0]
    assert "tune_mpc" in parent.data.tags[tracking.TAG_OVERRIDES]
    trials = client.search_runs([exp.experiment_id],
                                f"tags.mlflow.parentRunId = '{parent.info.run_id}'")
    assert len(trials) == 3 and all(r.info.status == "FINISHED" for r in trials)
    assert len({r.data.params["controller.H"] for r in trials} |
               {r.data.params["controller.rho"] for r in trials}) > 1  # sampled, not fixed
    sweep_dir = Path(parent.data.tags[tracking.TAG_SWEEP])
    best = OmegaConf.load(sweep_dir / "optimization_results.yaml")
    assert set(best.best_params) == {"controller.H", "controller.alpha", "controller.rho",
                                     "controller.q_weight"}
    values = [r.data.metrics["steps"] + 300 * (1 - r.data.metrics["success_rate"])
              for r in trials]
    assert float(best.best_value) == pytest.approx(min(values))


def test_optimize_metric_objective():
    from rodexp.cli import objective

    summary = {"steps": 30.0, "success_rate": 0.9, "steps_median_converged": float("nan")}
    assert objective(OmegaConf.create({}), summary) is summary
    assert objective(OmegaConf.create({"optimize_metric": "steps"}), summary) == 30.0
    expr = OmegaConf.create({"optimize_metric": "steps + 300 * (1 - success_rate)"})
    assert objective(expr, summary) == pytest.approx(60.0)
    for bad in ("steps_median_converged", "nope", "__import__('os')"):
        with pytest.raises(ValueError):
            objective(OmegaConf.create({"optimize_metric": bad}), summary)
    with pytest.raises(RuntimeError, match="job failed"):
        objective(OmegaConf.create({"optimize_metric": "steps"}),
                  {"status": "FAILED", "error": "boom"})
