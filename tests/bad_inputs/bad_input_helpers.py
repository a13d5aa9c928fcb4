"""Helpers of the bad-input suite: the ``rodexp`` command in a subprocess, a real MLflow
server that a test can kill and restart, an in-process job (config, MLflow run, context)."""

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path


def run_cli(args, outputs, extra_env=None, timeout=300, uri=None):
    """``python -m rodexp ARGS`` with its own outputs/ and MLflow store; returns the
    CompletedProcess and the wall time (s)."""
    env = dict(os.environ)
    env.pop("HYDRA_FULL_ERROR", None)
    env["RODEXP_OUTPUT_DIR"] = str(outputs)
    env["MLFLOW_TRACKING_URI"] = uri or "sqlite:///" + str(outputs / "mlflow.db")
    env.update(extra_env or {})
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "rodexp", *args], capture_output=True,
                          text=True, env=env, timeout=timeout, cwd=str(outputs.parent))
    return proc, time.monotonic() - t0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``mlflow server`` on 127.0.0.1:<port> with a SQLite store; ``start`` / ``kill``
    (SIGKILL: a crash, not a shutdown) / ``start`` again on the same port and store."""

    def __init__(self, folder: Path, template: Path) -> None:
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)
        self.db = folder / "mlflow.db"
        shutil.copy(template, self.db)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc = None

    def start(self, timeout: float = 90.0) -> None:
        mlflow_bin = Path(sys.executable).parent / "mlflow"
        cmd = [str(mlflow_bin) if mlflow_bin.exists() else "mlflow", "server",
               "--host", "127.0.0.1", "--port", str(self.port), "--workers", "1",
               "--backend-store-uri", "sqlite:///" + str(self.db),
               "--artifacts-destination", str(self.folder / "artifacts")]
        log = open(self.folder / "server.log", "a")  # noqa: SIM115 - closed with the process
        self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        log.close()
        deadline = time.monotonic() + timeout
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError("mlflow server exited: "
                                   + (self.folder / "server.log").read_text()[-3000:])
            try:
                with urllib.request.urlopen(self.url + "/health", timeout=2) as r:
                    if r.status == 200:
                        return
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise TimeoutError(f"mlflow server did not answer /health in {timeout} s")
            time.sleep(0.3)

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait(timeout=20)
        self.proc = None


class Job:
    """One in-process job as ``rodexp.cli.run`` builds it: composed config, MLflow run,
    RunContext with the given command-line overrides."""

    def __init__(self, outputs: Path, overrides: list[str], name: str) -> None:
        from hydra import compose, initialize_config_dir
        from hydra.core.global_hydra import GlobalHydra

        from rodexp import cli, tracking

        GlobalHydra.instance().clear()
        with initialize_config_dir(config_dir=cli.conf_dir(), version_base="1.3"):
            self.cfg = compose(config_name="config", overrides=overrides)
        cli.validate(self.cfg)
        self.run_dir = outputs / "runs" / name
        self.tracker = tracking.start_run(self.cfg, self.run_dir, None)
        self.ctx = tracking.RunContext(self.cfg, self.run_dir, self.tracker,
                                       overrides=overrides)
        self.run_id = self.tracker.run_id

    def close(self, status: str = "FINISHED") -> None:
        self.tracker.terminate(status)


