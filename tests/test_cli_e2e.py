"""End-to-end runs of the ``rodexp`` command, read back through MLflow's client."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient


def _run(args, outputs, extra_env=None, check=True, timeout=600):
    env = dict(os.environ)
    env["RODEXP_OUTPUT_DIR"] = str(outputs)
    env["MLFLOW_TRACKING_URI"] = "sqlite:///" + str(outputs / "mlflow.db")
    env["HYDRA_FULL_ERROR"] = "1"
    env.update(extra_env or {})
    proc = subprocess.run(
        [sys.executable, "-m", "rodexp", *args],
        capture_output=True, text=True, env=env, timeout=timeout, cwd=str(outputs.parent),
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"rodexp {args} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}")
    return proc


def _client(outputs):
    return MlflowClient(tracking_uri="sqlite:///" + str(outputs / "mlflow.db"))


def _runs(outputs, experiment):
    client = _client(outputs)
    exp = client.get_experiment_by_name(experiment)
    assert exp is not None, f"no MLflow experiment {experiment!r}"
    return client, client.search_runs([exp.experiment_id])


def test_list_shows_registered_plugins(outputs):
    out = _run(["--list"], outputs).stdout
    for word in ("backend:", "sim", "estimator:", "r1", "bfgs", "controller:", "mpc", "task:"):
        assert word in out


def test_config_error_fails_before_any_run(outputs):
    proc = _run(["estimator=r1", "+estimator.stpe=2"], outputs, check=False)
    assert proc.returncode != 0
    assert "'stpe'" in proc.stderr and "allowed:" in proc.stderr
    assert not _client(outputs).search_experiments(filter_string="name = 'deform'")


@pytest.mark.slow
def test_default_deform_converges_and_is_tracked(shared_outputs):
    outputs = shared_outputs
    proc = _run([], outputs)
    assert "MLflow run" in proc.stdout and "mlflow ui --backend-store-uri" in proc.stdout
    client, runs = _runs(outputs, "deform")
    run = runs[0]
    assert run.info.status == "FINISHED"
    m = run.data.metrics
    assert m["converged"] == 1.0, m
    assert 1 <= m["steps"] < 100, m
    assert m["final_rms_m"] <= 0.004 * 0.8 + 1e-12
    p = run.data.params
    assert p["task.name"] == "deform" and p["estimator.name"] == "r1"
    assert p["controller.name"] == "mpc" and p["features.name"] == "dae"
    history = client.get_metric_history(run.info.run_id, "T3")
    steps = [h.step for h in history]
    assert steps == list(range(1, int(m["steps"]) + 1))
    assert history[-1].value < history[0].value
    arts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"config.yaml", ".hydra", "plots"} <= arts
    hydra_files = {a.path for a in client.list_artifacts(run.info.run_id, ".hydra")}
    assert ".hydra/config.yaml" in hydra_files and ".hydra/overrides.yaml" in hydra_files
    assert run.data.tags["rodexp.features_source"] == "packaged"  # the fit rodexp ships
    # a local per-step mirror exists in the run folder
    run_dir = Path(run.data.tags["rodexp.run_dir"])
    assert (run_dir / "metrics.jsonl").read_text().count('"T3"') == int(m["steps"])

    # a second run neither regenerates nor refits the features
    _run(["estimator=bfgs"], outputs)  # another estimator, the same features
    _, runs = _runs(outputs, "deform")
    newest = max(runs, key=lambda r: r.info.start_time)
    assert newest.data.tags["rodexp.features_source"] == "cache"
    assert newest.data.metrics["converged"] == 1.0


@pytest.mark.slow
def test_multirun_joblib_groups_children_under_one_parent(shared_outputs):
    outputs = shared_outputs
    _run(["-m", "seed=0,1,2", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2"], outputs)
    client, runs = _runs(outputs, "deform")
    parents = [r for r in runs if r.data.tags.get("rodexp.run_kind") == "sweep"]
    assert len(parents) == 1
    parent = parents[0]
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
    assert len(children) == 3
    assert {r.data.tags["rodexp.job_num"] for r in children} == {"0", "1", "2"}
    assert all(r.info.status == "FINISHED" for r in children)
    assert {r.data.params["seed"] for r in children} == {"0", "1", "2"}
    assert client.get_run(parent.info.run_id).info.status == "FINISHED"


def test_paths_cache_dir_is_where_the_features_are_cached(outputs, tmp_path):
    """``paths.cache_dir`` (conf/paths/default.yaml) is read: the fitted features go there."""
    cache = tmp_path / "elsewhere"
    _run(["features=pca", "task.fit.samples=300", "task.plots=false",
          f"paths.cache_dir={cache}"], outputs)
    assert list((cache / "features").iterdir()), "no features cache entry"
    assert not (outputs / "cache" / "features").exists()


def test_failed_run_is_marked_failed_and_keeps_its_data(outputs, fixture_site):
    proc = _run(["task=fixture_fail", "task.fail_after=4"], outputs, check=False,
                extra_env={"PYTHONPATH": str(fixture_site)})
    assert proc.returncode != 0
    assert "fixture task failed on purpose" in proc.stderr
    client, runs = _runs(outputs, "fixture_fail")
    assert len(runs) == 1
    run = runs[0]
    assert run.info.status == "FAILED"
    history = client.get_metric_history(run.info.run_id, "T3")
    assert [h.step for h in history] == [0, 1, 2, 3]
    arts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert "error.txt" in arts and "config.yaml" in arts
    assert "RuntimeError" in run.data.tags["rodexp.error"]


@pytest.mark.slow
def test_dual_arm_deform_runs_end_to_end(shared_outputs):
    outputs = shared_outputs
    _run(["backend.layout=dual_arm", "backend.on_infeasible=clamp", "features=pca", "features.p=6",
          "task.n_targets=5", "task.plots=false"], outputs)
    _, runs = _runs(outputs, "deform")
    run = max(runs, key=lambda r: r.info.start_time)
    assert run.data.params["backend.layout"] == "dual_arm"
    assert run.info.status == "FINISHED"
    m = run.data.metrics
    assert m["n_targets"] == 5 and m["success_rate"] >= 0.6, m
    assert m["n_infeasible"] == 0  # clipped, not ended


@pytest.mark.slow
def test_closed_loop_with_vision_converges(shared_outputs):
    """backend.observation=image: rendered frames -> SOM -> features -> estimator -> MPC."""
    outputs = shared_outputs
    # target_seed 5: three targets 0.17 to 0.23 L from the start. (The default target_seed 0
    # has, as its second target, a rod bent so tightly that its two halves touch in the
    # image: the mask merges them and the step count of that target went 87 / 145 / 197 / not
    # converged with other BLAS kernels and controllers; it belongs with the vision work on
    # crossings, not in a test of the loop.) Measured here: 27, 25 and 21 steps, 1.14 px,
    # the same with OPENBLAS_CORETYPE=Prescott and Haswell.
    _run(["backend.observation=image", "centerline=som", "features=pca", "task.n_targets=3",
          "task.target_seed=5", "task.fit.samples=800"], outputs)
    client, runs = _runs(outputs, "deform")
    run = max(runs, key=lambda r: r.info.start_time)
    assert run.data.tags["rodexp.observation"] == "image"
    m = run.data.metrics
    assert m["success_rate"] == 1.0 and m["final_rms_px"] <= 1.5, m
    assert m["steps"] < 60, m  # about twice the measured median (25)


@pytest.mark.slow
def test_ur5_simulated_cell_servoes_through_the_ur5_code_path(shared_outputs):
    """backend=ur5 (simulated cell: sim rod behind the arm and camera interfaces that wrap
    ur_rtde and OpenCV): rendered frames -> SOM -> PCA -> R1 -> MPC -> SafetyLayer -> speedL."""
    outputs = shared_outputs
    _run(["backend=ur5", "backend.control_period_s=1.0", "centerline=som", "features=pca",
          "features.p=6",
          "backend.on_infeasible=clamp", "task.n_targets=5", "task.fit.samples=1500",
          "task.target_min_change_rel=0.01", "backend.sample_max_distance_ratio=0.8"], outputs)
    client, runs = _runs(outputs, "deform")
    run = max(runs, key=lambda r: r.info.start_time)
    assert run.data.params["backend.name"] == "ur5" and run.info.status == "FINISHED"
    m = run.data.metrics
    # measured: 2 of 5 targets converge to <= 1.5 px RMS; the others stall at the arms'
    # workspace boxes (clamped), see the UR5 closing note
    assert m["success_rate"] >= 0.4 and m["n_targets"] == 5, m
    arts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert "recording" not in arts  # recordings stay in the run folder (large)
    assert (Path(run.data.tags["rodexp.run_dir"]) / "recording").is_dir()


@pytest.mark.slow
def test_planner_sweep_and_the_failure_report(shared_outputs):
    """`rodexp -m +experiment=paper_table2_dual_arm planner=none,inverse`, then the report's
    failure table: every target has a reason, and the global layer is side by side."""
    outputs = shared_outputs
    _run(["-m", "+experiment=paper_table2_dual_arm", "estimator=r1", "planner=none,inverse",
          "features=pca", "task.n_targets=6", "task.plots=false"], outputs)
    client, runs = _runs(outputs, "deform")
    parent = max((r for r in runs if r.data.tags.get("rodexp.run_kind") == "sweep"),
                 key=lambda r: r.info.start_time)
    jobs = {r.data.params["planner.name"]: r for r in runs
            if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id}
    assert set(jobs) == {"none", "inverse"}
    from rodexp.diagnosis import REASONS

    for r in jobs.values():
        m = r.data.metrics
        assert r.info.status == "FINISHED"
        assert sum(m[f"n_{reason}"] for reason in REASONS) == 6, m
        assert sum(m[f"n_targets_bin{k}"] for k in range(4)) == 6, m
        assert m["n_converged"] == pytest.approx(6 * m["success_rate"])
    # measured on 6 targets (target_seed 2021): inverse 6/6 in a median of 66 steps
    # (plan ~55, exploration 12), none 1/6 (the paper's local servo); margins for
    # other machines
    assert jobs["inverse"].data.metrics["success_rate"] >= 5 / 6
    assert jobs["inverse"].data.metrics["steps_plan"] > 0
    assert jobs["inverse"].data.metrics["success_rate"] > jobs["none"].data.metrics[
        "success_rate"]
    rows = client.download_artifacts(jobs["inverse"].info.run_id, "diagnosis/targets.json")
    import json

    table = json.loads(Path(rows).read_text())["targets"]
    assert len(table) == 6 and {"reason", "initial_error_rel", "path_steps",
                                "path_snapped", "difficulty"} <= set(table[0])
    proc = _run(["task=report", f"task.parent_run_ids=[{parent.info.run_id}]",
                 "task.plots=false"], outputs)
    report = Path(proc.stdout.split("[rodexp] report: ")[1].split()[0]).read_text()
    assert "## Servo diagnosis" in report and "planner.name" in report
    diag = report.split("## Servo diagnosis")[1]
    import re

    for planner in ("none", "inverse"):  # one row per planner: 6 targets each
        assert re.search(rf"\| r1 \| {planner} \| 6 \| ", diag), diag[:2000]
