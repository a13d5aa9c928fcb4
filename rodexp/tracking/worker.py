"""The MLflow helper process of a ``rodexp`` job (:class:`rodexp.tracking.sink.ProcessSink`).

    python -m rodexp.tracking.worker [--sql]

It imports MLflow's client (``--sql``: and its SQL store) at once, then answers calls from
its standard input, one at a time, in order: each is a pickled ``(name, args, kwargs)`` of
:class:`~rodexp.tracking.sink.LocalSink` (``bind`` names the store, takes the job's
environment and folder of that moment, and opens the store), each
answer a pickled ``(True, value)`` or ``(False, (type, message, error code))``. It ends when
its input closes (the job ended, also by SIGKILL) or at ``close``. Its own output and
MLflow's go to standard error; Ctrl-C at the terminal reaches the job, not the helper
(its own session), and the job tells it the run's status.
"""

from __future__ import annotations

import os
import pickle
import sys


def _end() -> None:
    """Exit without tearing down MLflow's modules (about a second): every answered call is
    committed, and the job does not wait for this."""
    sys.stderr.flush()
    os._exit(0)


def main(argv: list[str]) -> int:
    inp = os.fdopen(os.dup(0), "rb")
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # a print here, or MLflow's, must not reach the answers
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    from mlflow.tracking import MlflowClient  # noqa: F401 - the import this process is for

    if "--sql" in argv:
        import mlflow.store.tracking.sqlalchemy_store  # noqa: F401

    from rodexp.tracking.sink import LocalSink, describe

    sink: LocalSink | None = None
    while True:
        try:
            name, args, kwargs = pickle.load(inp)
        except (EOFError, OSError, pickle.UnpicklingError):
            _end()
        if name == "close":
            _end()
        try:
            if name == "bind":  # the store, and the job's environment and folder now
                uri, env, cwd = args
                if env:
                    os.environ.clear()
                    os.environ.update(env)
                if cwd:
                    os.chdir(cwd)
                sink = LocalSink(uri)
                sink.client  # noqa: B018 - open the store now, before the first record
                value = None
            elif sink is None:
                raise RuntimeError(f"{name} before bind")
            else:
                value = getattr(sink, name)(*args, **kwargs)
            answer = (True, value)
        except Exception as exc:  # noqa: BLE001 - every error goes back to the job
            answer = (False, describe(exc))
        try:
            pickle.dump(answer, out)
            out.flush()
        except OSError:  # the job is gone
            _end()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
