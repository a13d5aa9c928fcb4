"""New SQLite tracking stores from a template of MLflow's schema (issue 17: a first job that
does not wait seconds for MLflow's migrations): the store made from it is the one MLflow
makes, MLflow uses it as such, and any problem falls back to MLflow's own creation."""

import sqlite3
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from rodexp import tracking
from rodexp.tracking import template


@pytest.fixture
def built(tmp_path_factory, monkeypatch):
    """A template built by today's code in a folder of its own, the only one looked in."""
    folder = tmp_path_factory.mktemp("schema")
    monkeypatch.setenv("RODEXP_SCHEMA_DIR", str(folder))
    path = template.build()
    assert path.parent == folder and path == template.template_path()
    return path


def _lines(sql: str | None) -> list[str]:
    """A CREATE statement's lines without their commas, sorted: MLflow itself writes the
    CHECK constraints of a table in a different order from one process to the next (they
    come from a set), so two stores MLflow made differ in that order only."""
    return sorted(line.strip().rstrip(",").strip() for line in (sql or "").splitlines())


def _schema(db: Path) -> tuple[list, list]:
    """(every table's, index's and trigger's SQL, the alembic revision) of a store."""
    con = sqlite3.connect(str(db))
    try:
        sql = sorted((kind, name, table, _lines(text)) for kind, name, table, text in
                     con.execute("SELECT type, name, tbl_name, sql FROM sqlite_master WHERE "
                                 "name NOT LIKE 'sqlite_%'"))
        rev = con.execute("SELECT version_num FROM alembic_version").fetchall()
    finally:
        con.close()
    return sql, rev


def test_a_store_from_the_template_is_the_store_mlflow_makes(built, tmp_path):
    made = tmp_path / "mlflow_made.db"
    MlflowClient("sqlite:///" + str(made)).search_experiments()  # MLflow's migrations
    ours = tmp_path / "out" / "mlflow.db"
    uri = "sqlite:///" + str(ours)
    assert tracking.check_store(uri) is False  # made from the template: not new
    assert ours.is_file() and not list(ours.parent.glob(".*tmp"))
    sql, rev = _schema(ours)
    assert (sql, rev) == _schema(made) and len(sql) > 20 and len(rev) == 1
    # MLflow opens it as a store of its own: the Default experiment, runs, metrics
    client = MlflowClient(uri)
    assert [e.name for e in client.search_experiments()] == ["Default"]
    exp = client.create_experiment("x")
    run = client.create_run(exp)
    client.log_metric(run.info.run_id, "m", 2.5, step=3)
    client.set_terminated(run.info.run_id)
    got = client.get_run(run.info.run_id)
    assert got.info.status == "FINISHED" and got.data.metrics == {"m": 2.5}


def test_an_existing_store_is_never_replaced(built, tmp_path):
    db = tmp_path / "mlflow.db"
    db.write_bytes(b"")  # e.g. made by another job a moment ago
    assert template.install(db) is False and db.read_bytes() == b""
    MlflowClient("sqlite:///" + str(db)).search_experiments()
    before = db.read_bytes()
    assert template.install(db) is False and db.read_bytes() == before


def test_no_template_or_a_damaged_one_leaves_the_store_to_mlflow(tmp_path, monkeypatch):
    folder = tmp_path / "schema"
    monkeypatch.setenv("RODEXP_SCHEMA_DIR", str(folder))
    db = tmp_path / "a" / "mlflow.db"
    db.parent.mkdir()
    assert template.template_path() is None and template.install(db) is False
    assert tracking.check_store("sqlite:///" + str(db)) is True  # new: MLflow creates it
    folder.mkdir()
    (folder / f"mlflow-schema_{template.template_key()}.db").write_bytes(b"not sqlite" * 99)
    other = tmp_path / "b" / "mlflow.db"
    other.parent.mkdir()
    assert template.install(other) is False
    assert not other.exists() and list(other.parent.iterdir()) == []
    assert tracking.check_store("sqlite:///" + str(other)) is True


def test_the_template_is_named_by_the_versions_that_built_it(built, monkeypatch):
    from importlib import metadata

    key = template.template_key()
    assert key == "_".join(f"{n}-{metadata.version(n)}" for n in ("mlflow", "sqlalchemy",
                                                                   "alembic"))
    assert built.name == f"mlflow-schema_{key}.db"
    # another MLflow version finds no template: its own migrations make its stores
    monkeypatch.setattr(template, "template_key", lambda: key.replace("mlflow-", "mlflow-0"))
    assert template.template_path() is None


def test_the_command_builds_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("RODEXP_SCHEMA_DIR", str(tmp_path / "x"))
    assert template.main([]) == 0
    assert str(template.template_path()) in capsys.readouterr().out
    (tmp_path / "file").write_text("x")
    assert template.main([str(tmp_path / "file" / "sub")]) == 1
    assert "not built" in capsys.readouterr().err
