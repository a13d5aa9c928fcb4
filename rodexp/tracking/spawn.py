"""Starting the MLflow helper process of a ``rodexp`` job (:mod:`rodexp.tracking.sink`).

Standard library only: the ``rodexp`` command (:mod:`rodexp.launch`) calls :func:`start`
before it imports anything else, so that MLflow's import in the helper overlaps all of the
job's own start.

``RODEXP_MLFLOW_PROCESS`` = ``auto`` (default: the helper for a command that runs one job,
when MLflow is not imported yet), ``1`` (the helper whenever the command runs one job), ``0``
(never). A command with a flag (``-m``/``--multirun``, ``--cfg``, ``--help``, ``--recover``,
...), a ``hydra.mode=`` override or ``list`` starts none: a sweep's jobs share their
worker's imports.
"""

from __future__ import annotations

import os
import subprocess
import sys

MODE_ENV = "RODEXP_MLFLOW_PROCESS"
MODES = ("auto", "1", "0")
_ALIASES = {"true": "1", "yes": "1", "on": "1", "false": "0", "no": "0", "off": "0"}

#: the helper started by :mod:`rodexp.launch` for this command, not yet taken by the CLI
STARTED: list[subprocess.Popen] = []


def mode() -> str:
    """``RODEXP_MLFLOW_PROCESS`` (``auto`` when unset); ValueError naming the allowed values."""
    raw = os.environ.get(MODE_ENV, "")
    value = raw.strip().lower() or "auto"
    value = _ALIASES.get(value, value)
    if value not in MODES:
        raise ValueError(f"{MODE_ENV}={raw!r} is not allowed: use auto, 1 or 0")
    return value


def wanted(argv: list[str]) -> bool:
    """Whether the command with ``argv`` gets the helper (module docstring). ValueError for
    a bad ``RODEXP_MLFLOW_PROCESS``."""
    if argv[:1] == ["list"] or any(a.startswith("-") or a.lstrip("+~").startswith(
            "hydra.mode=") for a in argv):
        return False
    m = mode()
    return m == "1" or (m == "auto" and "mlflow" not in sys.modules)


def uses_sql(uri: str | None) -> bool:
    """Whether the store is MLflow's SQL store: the default (no MLFLOW_TRACKING_URI) or a
    database URI."""
    return not uri or uri.split(":", 1)[0].split("+", 1)[0] in (
        "sqlite", "postgresql", "mysql", "mssql")


def start(argv: list[str]) -> subprocess.Popen | None:
    """Spawn the helper (``python -m rodexp.tracking.worker``) if :func:`wanted`, else None;
    ValueError for a bad ``RODEXP_MLFLOW_PROCESS``."""
    if not wanted(argv):
        return None
    return popen(uses_sql(os.environ.get("MLFLOW_TRACKING_URI")))


def popen(sql: bool = True) -> subprocess.Popen:
    """Spawn the helper; ``sql``: it imports MLflow's SQL store too while it waits."""
    return subprocess.Popen(
        [sys.executable, "-m", "rodexp.tracking.worker", *(["--sql"] if sql else [])],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        start_new_session=True)  # Ctrl-C at the terminal reaches the job, not the helper
