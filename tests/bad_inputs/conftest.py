"""Fixtures of the bad-input suite (helpers in bad_input_helpers.py)."""

import pytest
from bad_input_helpers import Job, Server, run_cli


@pytest.fixture
def cli(outputs):
    return lambda args, **kw: run_cli(args, outputs, **kw)


@pytest.fixture
def mlflow_server_ctl(tmp_path, mlflow_db_template):
    server = Server(tmp_path / "server", mlflow_db_template)
    try:
        yield server
    finally:
        server.kill()


@pytest.fixture
def job(outputs):
    made = []

    def make(overrides, name="job"):
        j = Job(outputs, list(overrides), name)
        made.append(j)
        return j

    yield make
    for j in made:
        if not j.tracker._done.is_set():
            j.close("FAILED")
