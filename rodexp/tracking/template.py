"""A new SQLite tracking store made from a template of MLflow's schema, in milliseconds.

MLflow creates the schema of a new SQLite store by running every one of its migrations
(alembic), which takes seconds: 5.8 s for ``MlflowClient(...).create_experiment`` on a new
file against 0.09 s on a copy of an empty store, on a 2-core AMD EPYC at 2.0 GHz (issue 17).
On a first job that is the critical path: the job is done before its helper process has
finished creating the store.

So the first new store of an installation is made once, the way MLflow makes every store
(``mlflow.store.db.utils._initialize_tables``: its initial tables, then all migrations), and
kept as a *template*; :func:`install` copies it into place for every later new store, before
MLflow opens it. MLflow then finds every table at its head revision (its
``_verify_schema`` check passes, as on any existing store), skips the migrations and adds its
``Default`` experiment as it does on a new store. The template holds the schema only (no
experiment, no run), so a store made from it is the store MLflow would have made.

A template is valid for the versions of MLflow, SQLAlchemy and alembic that built it (its
file name holds them: :func:`template_key`), and is looked for under
``$RODEXP_SCHEMA_DIR``, else ``<sys.prefix>/share/rodexp`` (the environment rodexp runs in)
and ``~/.cache/rodexp`` (``$XDG_CACHE_HOME``). ``scripts/install`` builds it
(``python -m rodexp.tracking.template``); without one, a new store is created by MLflow as
before, with the one-line notice of :func:`rodexp.tracking.store.announce_if_new`.
"""

from __future__ import annotations

import os
import sqlite3
import sys
import time
from pathlib import Path

__all__ = ["template_key", "template_dirs", "template_path", "build", "install", "main"]

_PACKAGES = ("mlflow", "sqlalchemy", "alembic")


def template_key() -> str | None:
    """``mlflow-<v>_sqlalchemy-<v>_alembic-<v>`` of the installed versions (read from the
    packages' metadata, nothing imported), or None when one is not installed."""
    from importlib import metadata

    parts = []
    for name in _PACKAGES:
        try:
            parts.append(f"{name}-{metadata.version(name)}")
        except metadata.PackageNotFoundError:
            return None
    return "_".join(parts)


def template_dirs() -> list[Path]:
    """Where templates are looked for, in order (the first writable one gets a new one)."""
    env = os.environ.get("RODEXP_SCHEMA_DIR")
    if env:
        return [Path(env).expanduser()]
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return [Path(sys.prefix) / "share" / "rodexp", cache / "rodexp"]


def template_path() -> Path | None:
    """The template for the installed versions, if one has been built; else None."""
    key = template_key()
    if key is None:
        return None
    for folder in template_dirs():
        path = folder / f"mlflow-schema_{key}.db"
        if path.is_file():
            return path
    return None


def _is_schema(path: Path) -> bool:
    """Whether ``path`` is an SQLite database with MLflow's tables and a schema revision."""
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            names = {r[0] for r in con.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")}
            rev = con.execute("SELECT version_num FROM alembic_version").fetchall()
        finally:
            con.close()
    except sqlite3.Error:
        return False
    return {"experiments", "runs", "metrics", "alembic_version"} <= names and len(rev) == 1


def build(folder: Path | None = None) -> Path:
    """Build the template for the installed versions (MLflow's own schema creation on an
    empty file, checked with MLflow's own schema check) and return its path. Written aside
    and renamed into place, so a parallel build or reader never sees half of one.
    ``folder``: where (default: the first writable of :func:`template_dirs`)."""
    import sqlalchemy
    from mlflow.store.db import utils

    key = template_key()
    if key is None:
        raise RuntimeError(f"cannot build an MLflow schema template: one of {_PACKAGES} is "
                           "not installed")
    errors = []
    for where in ([Path(folder)] if folder is not None else template_dirs()):
        try:
            where.mkdir(parents=True, exist_ok=True)
            tmp = where / f".mlflow-schema_{key}.{os.getpid()}.tmp.db"
            tmp.unlink(missing_ok=True)
        except OSError as exc:
            errors.append(f"{where}: {exc.strerror or exc}")
            continue
        try:
            engine = sqlalchemy.create_engine("sqlite:///" + str(tmp))
            try:
                utils._initialize_tables(engine)  # what MLflow runs on every new store
                utils._verify_schema(engine)  # at the head revision of this MLflow
            finally:
                engine.dispose()
            if not _is_schema(tmp):
                raise RuntimeError(f"{tmp}: MLflow's schema creation left no usable schema")
            path = where / f"mlflow-schema_{key}.db"
            os.replace(tmp, path)
            return path
        finally:
            tmp.unlink(missing_ok=True)
    raise OSError("cannot write an MLflow schema template in any of: " + "; ".join(errors))


def install(db: Path) -> bool:
    """Make the new SQLite store ``db`` a copy of the template, if there is one and ``db``
    does not exist yet; True when it did. The copy is written aside and hard-linked into
    place, which fails if ``db`` appeared meanwhile (a parallel job made it first: its store
    is used, as made). Any problem (no template, a damaged one, a folder that takes no
    links): False, and MLflow creates the store itself."""
    db = Path(db)
    if db.exists():
        return False
    src = template_path()
    if src is None:
        return False
    import shutil

    tmp = db.parent / f".{db.name}.{os.getpid()}.template.tmp"
    try:
        shutil.copyfile(src, tmp)
        if not _is_schema(tmp):
            return False
        os.link(tmp, db)
        return True
    except OSError:
        return False
    finally:
        try:
            tmp.unlink()
        except OSError:
            pass


def main(argv: list[str] | None = None) -> int:
    """``python -m rodexp.tracking.template [FOLDER]``: build the template, print its path."""
    args = sys.argv[1:] if argv is None else argv
    if args and args[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    import logging
    import warnings

    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():  # MLflow's migrations' own deprecation warnings
            warnings.simplefilter("ignore")
            import mlflow  # noqa: F401 - configures its loggers, quieted next

            logging.getLogger("mlflow").setLevel(logging.WARNING)
            path = build(Path(args[0]) if args else None)
    except Exception as exc:  # noqa: BLE001 - reported, new stores are made by MLflow instead
        print(f"[rodexp] MLflow schema template not built ({exc}); new tracking stores are "
              "created by MLflow's migrations instead (a few seconds each)", file=sys.stderr)
        return 1
    print(f"[rodexp] MLflow schema template for new tracking stores: {path} "
          f"({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
