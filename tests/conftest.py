"""Shared fixtures. Every test that runs a task gets its own outputs/ folder and MLflow store."""

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def outputs(tmp_path, monkeypatch):
    """An isolated outputs/ folder and SQLite MLflow store for one test."""
    root = tmp_path / "outputs"
    monkeypatch.setenv("RODEXP_OUTPUT_DIR", str(root))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "sqlite:///" + str(root / "mlflow.db"))
    root.mkdir()
    return root


@pytest.fixture(scope="session")
def shared_outputs(tmp_path_factory):
    """One outputs/ folder shared by the slow end-to-end tests (features cache reused)."""
    return Path(tmp_path_factory.mktemp("shared_outputs"))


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
