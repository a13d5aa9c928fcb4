"""Shared fixtures. Every test that runs a task gets its own outputs/ folder and MLflow store."""

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def mlflow_db_template(tmp_path_factory):
    """An empty, fully migrated MLflow SQLite store. Creating one costs ~10 s of schema
    migrations, so tests copy this file instead of each creating their own."""
    from mlflow.tracking import MlflowClient

    path = tmp_path_factory.mktemp("mlflow_template") / "mlflow.db"
    MlflowClient(tracking_uri="sqlite:///" + str(path)).search_experiments()
    return path


def make_outputs(root: Path, template: Path) -> Path:
    import shutil

    root.mkdir(parents=True, exist_ok=True)
    if not (root / "mlflow.db").exists():
        shutil.copy(template, root / "mlflow.db")
    return root


@pytest.fixture
def outputs(tmp_path, monkeypatch, mlflow_db_template):
    """An isolated outputs/ folder and SQLite MLflow store for one test."""
    root = make_outputs(tmp_path / "outputs", mlflow_db_template)
    monkeypatch.setenv("RODEXP_OUTPUT_DIR", str(root))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "sqlite:///" + str(root / "mlflow.db"))
    return root


@pytest.fixture(scope="session")
def shared_outputs(tmp_path_factory, mlflow_db_template):
    """One outputs/ folder shared by the slow end-to-end tests (features cache reused)."""
    return make_outputs(Path(tmp_path_factory.mktemp("shared")) / "outputs", mlflow_db_template)


FIXTURE_PKG = Path(__file__).parent / "fixtures" / "rodexp_fixture_plugin"


@pytest.fixture(scope="session")
def fixture_site(tmp_path_factory):
    """The tiny third-party plugin package, pip-installed into a folder of its own.

    Returns the folder; put it on sys.path (in-process) or PYTHONPATH (subprocesses)."""
    import subprocess
    import sys

    target = tmp_path_factory.mktemp("site")
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation",
         "--quiet", "--target", str(target), str(FIXTURE_PKG)],
        check=True,
    )
    return target
