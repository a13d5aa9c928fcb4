"""The ``rodexp`` command's entry point: start MLflow's helper process first
(:mod:`rodexp.tracking.spawn`), then run :func:`rodexp.cli.main`."""

from __future__ import annotations

import sys
from typing import Any


def main() -> Any:
    from rodexp.tracking import spawn

    try:
        proc = spawn.start(sys.argv[1:])
    except (OSError, ValueError):
        proc = None  # the CLI tries again and says why
    if proc is not None:
        spawn.STARTED.append(proc)
    from rodexp.cli import main as cli_main

    return cli_main()
