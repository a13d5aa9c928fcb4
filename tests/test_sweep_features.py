"""The paper's DAE vs PCA comparison as a real ``rodexp -m +experiment=features_vs_pca`` sweep,
made tiny (few shapes, 2 DAE epochs), read back through MLflow's client."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mlflow.tracking import MlflowClient

from rodexp import cli


def _experiment_override(name: str) -> str:
    """``+experiment=NAME`` (DESIGN.md); ``experiment=NAME`` while the primary config still
    lists ``experiment: null`` in its defaults (Hydra refuses ``+`` for an existing entry)."""
    defaults = yaml.safe_load((Path(cli.conf_dir()) / "config.yaml").read_text())["defaults"]
    listed = any(isinstance(d, dict) and "experiment" in d for d in defaults)
    return f"experiment={name}" if listed else f"+experiment={name}"


@pytest.mark.slow
def test_features_vs_pca_sweep_runs_six_jobs_with_summary(outputs):
    env = dict(os.environ, RODEXP_OUTPUT_DIR=str(outputs), HYDRA_FULL_ERROR="1",
               MLFLOW_TRACKING_URI="sqlite:///" + str(outputs / "mlflow.db"))
    args = ["-m", _experiment_override("features_vs_pca"), "task.n_samples=300",
            "task.n_test=50", "task.max_epochs=2", "task.timing_repeats=5", "task.plots=false",
            "task.landscape.n_pairs=3"]
    proc = subprocess.run([sys.executable, "-m", "rodexp", *args], capture_output=True,
                          text=True, env=env, timeout=300, cwd=str(outputs.parent))
    assert proc.returncode == 0, f"{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"

    client = MlflowClient(tracking_uri=env["MLFLOW_TRACKING_URI"])
    exp = client.get_experiment_by_name("train_features")
    runs = client.search_runs([exp.experiment_id])
    parents = [r for r in runs if r.data.tags.get("rodexp.run_kind") == "sweep"]
    assert len(parents) == 1
    parent = parents[0]
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
    assert len(children) == 6 and all(r.info.status == "FINISHED" for r in children)
    combos = {(r.data.params["features.name"], r.data.params["features.p"]) for r in children}
    assert combos == {(f, p) for f in ("dae", "pca") for p in ("2", "4", "6")}
    # every job trained on the same shapes (one cached in-process dataset)
    assert len({r.data.tags["rodexp.dataset_sha256"] for r in children}) == 1
    assert len(list((outputs / "cache" / "datasets").glob("*/dataset.npz"))) == 1

    sweep_dir = Path(parent.data.tags["rodexp.sweep_dir"])
    summary = (sweep_dir / "summary.md").read_text()
    assert "| p | DAE recon_error | PCA recon_error | DAE / PCA | DAE steerable |" in summary
    # the landscape beside the reconstruction error, its paths made once for all six jobs
    assert all("landscape_steerable" in r.data.metrics for r in children)
    assert len(list((outputs / "cache" / "landscape").glob("*.npz"))) == 1
    rows = [ln for ln in summary.splitlines() if ln.startswith(("| 2 |", "| 4 |", "| 6 |"))]
    assert len(rows) == 3 and all("| - |" not in ln.split("DAE")[0] for ln in rows)
    for ln in rows:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        float(cells[1]), float(cells[2])  # both columns filled
        assert 0 <= float(cells[4]) <= 1 and 0 <= float(cells[5]) <= 1  # steerable
    assert "summary.md" in {a.path for a in client.list_artifacts(parent.info.run_id)}
    assert client.get_run(parent.info.run_id).info.status == "FINISHED"
