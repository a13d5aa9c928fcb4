"""Task ``report``: tables (markdown + CSV) and figures (PNG) from MLflow runs."""

import csv
import json
import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from rodexp import tracking
from rodexp.plugins.tasks.report import ReportConfig, ReportTask


def _rodexp(args, outputs, timeout=300):
    env = dict(os.environ)
    env["RODEXP_OUTPUT_DIR"] = str(outputs)
    env["MLFLOW_TRACKING_URI"] = "sqlite:///" + str(outputs / "mlflow.db")
    env["HYDRA_FULL_ERROR"] = "1"
    proc = subprocess.run([sys.executable, "-m", "rodexp", *args], capture_output=True,
                          text=True, env=env, timeout=timeout, cwd=str(outputs.parent))
    assert proc.returncode == 0, f"rodexp {args}:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    return proc


def _fake_run(outputs, task, params, metrics, status="FINISHED"):
    """A finished job run as the task would log it (for the sections whose tasks are slow)."""
    cfg = OmegaConf.create({"task": {"name": task}, "paths": {"output_root": str(outputs)},
                            **params})
    tr = tracking.start_run(cfg, outputs / "fake" / uuid.uuid4().hex[:8], None)
    tr.log_metrics(metrics)
    tr.terminate(status)
    return tr.run_id


def _fake_features_and_bench(outputs):
    recon = {("dae", 2): 0.004, ("pca", 2): 0.009, ("dae", 4): 0.001, ("pca", 4): 0.003,
             ("dae", 6): 0.002, ("pca", 6): 0.0025}
    for (name, p), err in recon.items():
        _fake_run(outputs, "train_features", {"features": {"name": name, "p": p}},
                  {"recon_error": err})
    _fake_run(outputs, "bench_centerline",
              {"task": {"name": "bench_centerline", "extractors": ["som", "kmeans", "thinning"],
                        "difficulties": ["clean", "noise"]}},
              {"extract_ms_som": 3.0, "extract_ms_kmeans": 20.0, "extract_ms_thinning": 5.0,
               "centerline_error_px_som": 0.5, "centerline_error_px_kmeans": 0.7,
               "centerline_error_px_thinning": 0.9, "centerline_error_px_som_noise": 0.8})


def _csv(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


class _Ctx:
    """The part of RunContext the report uses."""

    def __init__(self, outputs):
        self.output_root = outputs
        self.run_id = "test"
        self.logged, self.tags = [], {}

    def log_artifact(self, path, artifact_path=None):
        self.logged.append(Path(path).name)

    def set_tag(self, key, value):
        self.tags[key] = value


def test_report_skips_empty_sections_and_reads_fake_runs(outputs, tmp_path):
    _fake_features_and_bench(outputs)
    ctx = _Ctx(outputs)
    summary = ReportTask(ReportConfig(output_dir=str(tmp_path / "rep"))).run(ctx)
    md = (tmp_path / "rep" / "report.md").read_text()
    assert summary["n_sections"] == 2
    # Table 2, the diagnosis, the landscape and Fig. 6
    assert md.count("_Skipped: no finished `deform` run selected") == 4
    assert "_Skipped: no finished `validate_jacobian` run selected" in md
    fig1 = _csv(tmp_path / "rep" / "fig1.csv")
    assert [r["p"] for r in fig1] == ["2", "4", "6"]
    assert all(r["DAE below PCA"] == "yes" for r in fig1)
    assert "best p for the DAE: **4** (as in the paper)" in md
    t4 = {r["extractor"]: r for r in _csv(tmp_path / "rep" / "table4.csv")}
    assert set(t4) == {"som", "kmeans", "thinning"}
    assert float(t4["som"]["paper s per frame"]) == 0.38
    assert float(t4["kmeans"]["paper / ours"]) == pytest.approx(980 / 20)
    assert _csv(tmp_path / "rep" / "table4_levels.csv")[0]["error px: noise"] == "0.8"
    assert {"report.md", "fig1.csv", "fig1_recon_error.png", "table4.csv"} <= set(ctx.logged)


@pytest.mark.slow
def test_report_on_a_real_sweep_and_validation_run(outputs):
    _rodexp(["-m", "estimator=r1,bfgs", "task.n_targets=2"], outputs)
    _rodexp(["task=validate_jacobian", "estimator=sr1", "task.steps_per_rev=24"], outputs)
    _fake_features_and_bench(outputs)
    proc = _rodexp(["task=report"], outputs)
    client = MlflowClient(tracking.tracking_uri(outputs))
    exp = client.get_experiment_by_name("report")
    run = client.search_runs([exp.experiment_id])[0]
    assert run.info.status == "FINISHED"
    assert run.data.metrics["n_sections"] == 7.0  # the landscape section included
    out = Path(run.data.tags["rodexp.report_dir"])
    assert out.parent == outputs / "reports" and str(out) in proc.stdout
    md = (out / "report.md").read_text()
    for title in ("Table 2", "Servo diagnosis", "Landscape", "Table 4", "Fig. 1", "Fig. 6",
                  "Fig. 2"):
        assert f"## {title}" in md
    assert "R1 58 / 33.64 s, SR1 48 / 27.84 s, DFP 32 / 18.56 s, BFGS 22 / 12.76 s." in md
    failures = {r["estimator"]: r for r in _csv(out / "failures.csv")}
    assert set(failures) == {"r1", "bfgs"} and float(failures["r1"]["targets"]) == 2
    assert (out / "success_by_difficulty.csv").exists()
    assert "Skipped" not in md
    t2 = {r["estimator"]: r for r in _csv(out / "table2.csv")}
    assert set(t2) == {"r1", "bfgs"}
    assert t2["r1"]["paper steps"] == "58" and t2["bfgs"]["paper time (s)"] == "12.76"
    assert float(t2["bfgs"]["targets"]) == 2 and 0 <= float(t2["r1"]["success rate"]) <= 1
    t3 = _csv(out / "fig6_T3.csv")
    assert {r["curve"] for r in t3} == {"r1", "bfgs"} and {r["metric"] for r in t3} == {"T3"}
    steps = [int(r["step"]) for r in t3 if r["curve"] == "r1"]
    assert steps == sorted(steps) and steps[0] == 1
    t12 = _csv(out / "fig2_T1_T2.csv")
    assert {r["metric"] for r in t12} == {"T1", "T2"}
    assert len([r for r in t12 if r["metric"] == "T1"]) == 24
    for png in ("table2_steps.png", "fig6_T3.png", "fig2_T1_T2.png", "fig1_recon_error.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    arts = {a.path for a in client.list_artifacts(run.info.run_id, "report")}
    assert {"report/report.md", "report/table2.csv", "report/fig6_T3.png"} <= arts
    assert json.loads((out / "files.json").read_text())[0] == "report.md"


def test_report_tells_the_fitting_physics_apart(outputs, tmp_path):
    """A transfer run (features fitted on the sim, servo on elastica) and the runs beside it
    are separate rows: task.fit.backend, empty for the run's own backend, shows as it."""
    cases = [("sim", "", 20, 18), ("elastica", "sim", 20, 19), ("elastica", "", 20, 17)]
    for backend, fit_backend, n, ok in cases:
        _fake_run(outputs, "deform",
                  {"backend": {"name": backend, "layout": "paper_sim"},
                   "estimator": {"name": "r1"},
                   "task": {"name": "deform", "fit": {"backend": fit_backend}}},
                  {"n_targets": n, "success_rate": ok / n, "n_converged": ok,
                   "n_stalled": n - ok, "steps": 35.0, "steps_median_converged": 35.0})
    ReportTask(ReportConfig(output_dir=str(tmp_path / "rep"), selection="all")).run(
        _Ctx(outputs))
    rows = _csv(tmp_path / "rep" / "failures.csv")
    got = {(r["backend.name"], r["task.fit.backend"]): float(r["success"]) for r in rows}
    assert got == {("sim", "sim"): 0.9, ("elastica", "sim"): 0.95,
                   ("elastica", "elastica"): 0.85}
