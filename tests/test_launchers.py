"""Sweeps through the real launchers: Ray (a local Ray, and a running cluster reached through
``RAY_ADDRESS``) and SLURM (a one-node cluster from Debian's slurm-wlm, set up here).

Each runs ``rodexp -m <launcher> seed=0,1 features=pca task.n_targets=2`` and checks the MLflow
store: one FINISHED parent run (the sweep) holding two FINISHED job runs with their params
and metrics (summary metrics and the per-step T3 history).

The Ray tests need the ``[ray]`` extra (``pip install -e ".[ray]"``; ``.ci/run`` installs
it): without it they are skipped, and fail under CI (``CI`` set). The SLURM test needs root
and either the Debian packages ``slurm-wlm`` and ``munge`` (``.ci/run`` installs them) or
apt-get to install them; otherwise it is skipped with the reason. Every Ray and SLURM
process is started here, on 127.0.0.1, and stopped here by its process id.
"""

from __future__ import annotations

import importlib.util
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

# one worker runs them one after the other (scripts/test runs pytest-xdist with --dist
# loadgroup): two Ray clusters or a Ray cluster beside SLURM would share the two cores
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("clusters")]

SWEEP = ["seed=0,1", "features=pca", "task.n_targets=2"]
VENV_BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(outputs: Path, uri: str | None = None, **extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("RAY_", "SLURM_"))}
    env["RODEXP_OUTPUT_DIR"] = str(outputs)
    env["MLFLOW_TRACKING_URI"] = uri or "sqlite:///" + str(outputs / "mlflow.db")
    env["RAY_USAGE_STATS_ENABLED"] = "0"  # no usage report to the outside
    env.update(extra)
    return env


def _rodexp(args: list[str], env: dict, cwd: Path, timeout: float = 900):
    proc = subprocess.run([sys.executable, "-m", "rodexp", "-m", *args], env=env, cwd=str(cwd),
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"rodexp -m failed ({proc.returncode}):\n" \
        f"{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}"
    return proc


def _check_sweep(uri: str, n_jobs: int = 2) -> None:
    """One FINISHED sweep parent with n_jobs FINISHED children, seeds 0.., with metrics."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    ids = [e.experiment_id for e in client.search_experiments()]
    runs = client.search_runs(ids, max_results=1000)
    parents = [r for r in runs if r.data.tags.get("rodexp.run_kind") == "sweep"]
    assert len(parents) == 1, [r.data.tags for r in runs]
    parent = parents[0]
    assert parent.info.status == "FINISHED"
    assert parent.data.tags["rodexp.n_jobs"] == str(n_jobs)
    assert parent.data.tags["rodexp.n_failed"] == "0"
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
    assert len(children) == n_jobs
    assert sorted(int(c.data.params["seed"]) for c in children) == list(range(n_jobs))
    for c in children:
        assert c.info.status == "FINISHED"
        assert c.data.tags["rodexp.sweep_id"] == parent.info.run_id
        m = c.data.metrics
        assert m["n_targets"] == 2.0 and 0.0 <= m["success_rate"] <= 1.0
        assert m["steps"] >= 1 and math.isfinite(m["final_T3"])
        history = client.get_metric_history(c.info.run_id, "T3")  # per step
        assert len(history) >= 2 and all(math.isfinite(h.value) for h in history)
        assert c.data.params["features.name"] == "pca"


# ------------------------------------------------------------------ Ray
def _need_ray() -> None:
    missing = [m for m in ("ray", "hydra_plugins.hydra_ray_launcher")
               if importlib.util.find_spec(m) is None]
    if missing:
        msg = (f"the [ray] extra is not installed ({', '.join(missing)} missing): "
               'pip install -e ".[ray]" (.ci/run installs it)')
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)


def test_ray_sweep_on_a_local_ray_with_2_cpus(tmp_path, mlflow_db_template):
    _need_ray()
    outputs = tmp_path / "outputs"
    outputs.mkdir()
    shutil.copy(mlflow_db_template, outputs / "mlflow.db")
    env = _env(outputs)
    _rodexp(["hydra/launcher=ray_cpu", "hydra.launcher.ray.init.num_cpus=2",
             # this machine's Ray on loopback, without the dashboard (faster start-up)
             "+hydra.launcher.ray.init._node_ip_address=127.0.0.1",
             "+hydra.launcher.ray.init.include_dashboard=false", *SWEEP], env, tmp_path)
    _check_sweep(env["MLFLOW_TRACKING_URI"])


def test_ray_sweep_on_a_running_cluster_through_ray_address(tmp_path, mlflow_db_template):
    """The recipe of docs/sweeps.md: RAY_ADDRESS names the cluster, the tracking URI is
    forwarded to the workers (runtime_env), the outputs are a path every node sees. The head
    node is started with neither MLFLOW_TRACKING_URI nor RODEXP_OUTPUT_DIR, and the store is
    outside the outputs folder, so jobs that did not get the URI would not be found."""
    _need_ray()
    outputs = tmp_path / "shared_outputs"
    store = tmp_path / "store"
    store.mkdir()
    shutil.copy(mlflow_db_template, store / "mlflow.db")
    uri = "sqlite:///" + str(store / "mlflow.db")
    port = _free_port()
    head_env = {k: v for k, v in os.environ.items()
                if k not in ("MLFLOW_TRACKING_URI", "RODEXP_OUTPUT_DIR")
                and not k.startswith("RAY_")}
    head_env["RAY_USAGE_STATS_ENABLED"] = "0"
    head_dir = tmp_path / "head"
    head_dir.mkdir()
    log = open(tmp_path / "ray_head.log", "w")  # noqa: SIM115 - closed below
    head = subprocess.Popen(
        [str(VENV_BIN / "ray"), "start", "--head", "--block", "--node-ip-address=127.0.0.1",
         f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
         "--disable-usage-stats"],
        cwd=str(head_dir), env=head_env, stdout=log, stderr=subprocess.STDOUT,
        start_new_session=True)
    try:
        _wait_for_port(port, head, tmp_path / "ray_head.log")
        env = _env(outputs, uri=uri, RAY_ADDRESS=f"127.0.0.1:{port}")
        _rodexp(["hydra/launcher=ray_cpu", f"paths.output_root={outputs}",
                 f"+hydra.launcher.ray.init.runtime_env.env_vars.MLFLOW_TRACKING_URI={uri}",
                 *SWEEP], env, tmp_path)
        _check_sweep(uri)
        assert not (outputs / "mlflow.db").exists()  # the jobs used the forwarded URI
    finally:
        _stop_group(head)
        log.close()


def _wait_for_port(port: int, proc: subprocess.Popen, log: Path, timeout: float = 180) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if proc.poll() is not None:
            pytest.fail(f"ray start exited ({proc.returncode}):\n{log.read_text()[-3000:]}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                time.sleep(2.0)  # the GCS listens before the raylet has registered
                return
        time.sleep(0.5)
    pytest.fail(f"Ray head did not listen on 127.0.0.1:{port} in {timeout:.0f} s:\n"
                f"{log.read_text()[-3000:]}")


def _stop_group(proc: subprocess.Popen, timeout: float = 60) -> None:
    """SIGTERM to the process group this test started (``ray start --block`` stops the
    Ray processes it started on SIGTERM), SIGKILL if it does not end."""
    if proc.poll() is not None:
        return
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)


# ------------------------------------------------------------------ SLURM
SLURM_BINARIES = ("slurmctld", "slurmd", "munged", "sbatch", "sinfo", "scontrol")


def _slurm_available() -> str | None:
    """None when SLURM can be started here, else the reason it cannot."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        return "a one-node SLURM needs root (slurmd runs jobs as their users)"
    if all(shutil.which(b) for b in SLURM_BINARIES):
        return None
    if not shutil.which("apt-get"):
        return "slurm-wlm and munge are not installed and there is no apt-get to install them"
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    cmd = ["apt-get", "install", "-y", "-qq", "--no-install-recommends", "slurm-wlm", "munge"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    if proc.returncode != 0:
        subprocess.run(["apt-get", "update", "-qq"], env=env, capture_output=True, timeout=900)
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    if proc.returncode != 0 or not all(shutil.which(b) for b in SLURM_BINARIES):
        return f"apt-get install slurm-wlm munge failed: {proc.stderr.strip()[-500:]}"
    return None


@pytest.fixture(scope="module")
def slurm_cluster():
    """A one-node SLURM cluster (this machine, every core) with its own munged, config,
    ports and state under a temporary folder; yields the environment that reaches it
    (SLURM_CONF). Stopped by process id at the end."""
    reason = _slurm_available()
    if reason:
        pytest.skip(reason)
    root = Path(tempfile.mkdtemp(prefix="rodexp-slurm-"))  # short: socket paths are limited
    for d in ("state", "spool", "log", "munge"):
        (root / d).mkdir(parents=True, exist_ok=True)
    os.chmod(root / "munge", 0o700)
    key = root / "munge" / "munge.key"
    key.write_bytes(os.urandom(1024))
    os.chmod(key, 0o400)
    sock = root / "munge" / "munge.socket"
    munge_pid = root / "munge" / "munged.pid"
    subprocess.run(["munged", "--force", f"--socket={sock}", f"--key-file={key}",
                    f"--pid-file={munge_pid}", f"--log-file={root / 'log' / 'munged.log'}",
                    f"--seed-file={root / 'munge' / 'munged.seed'}"],
                   check=True, capture_output=True, timeout=60)
    host = socket.gethostname().split(".")[0]
    cpus = os.cpu_count() or 1
    mem_mb = int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**20 * 0.8)
    conf = root / "slurm.conf"
    conf.write_text(f"""\
ClusterName=rodexp-test
SlurmctldHost={host}(127.0.0.1)
SlurmctldPort={_free_port()}
SlurmdPort={_free_port()}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={sock}
StateSaveLocation={root / 'state'}
SlurmdSpoolDir={root / 'spool'}
SlurmctldPidFile={root / 'slurmctld.pid'}
SlurmdPidFile={root / 'slurmd.pid'}
SlurmctldLogFile={root / 'log' / 'slurmctld.log'}
SlurmdLogFile={root / 'log' / 'slurmd.log'}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
MpiDefault=none
NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} RealMemory={mem_mb} State=UNKNOWN
PartitionName=rodexp Nodes={host} Default=YES MaxTime=INFINITE State=UP
""")
    env = dict(os.environ, SLURM_CONF=str(conf))
    started = []
    try:
        for daemon in ("slurmctld", "slurmd"):
            proc = subprocess.run([daemon, "-f", str(conf)], env=env, capture_output=True,
                                  text=True, timeout=60)
            assert proc.returncode == 0, f"{daemon}: {proc.stderr}"
            started.append(root / f"{daemon}.pid")
        t0 = time.monotonic()
        state = ""
        while time.monotonic() - t0 < 60:
            state = subprocess.run(["sinfo", "-h", "-o", "%T"], env=env, capture_output=True,
                                   text=True, timeout=30).stdout.strip()
            if state == "idle":
                break
            time.sleep(1.0)
        assert state == "idle", (f"the SLURM node is {state!r}, not idle:\n"
                                 f"{(root / 'log' / 'slurmctld.log').read_text()[-2000:]}")
        yield {"SLURM_CONF": str(conf)}
        # let the job steps end (their slurmstepd reports to slurmd) before stopping it
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60 and subprocess.run(
                ["squeue", "-h"], env=env, capture_output=True, text=True,
                timeout=30).stdout.strip():
            time.sleep(1.0)
    finally:
        for pid_file in [*started, munge_pid]:
            _kill_pid_file(pid_file)
        _kill_job_steps(conf)
        shutil.rmtree(root, ignore_errors=True)


def _kill_job_steps(conf: Path) -> None:
    """SIGKILL what is left of this cluster's job steps (slurmstepd processes whose
    environment names this cluster's SLURM_CONF; none after a normal end)."""
    mark = f"SLURM_CONF={conf}".encode()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            if not (proc / "comm").read_text().startswith("slurmstepd"):
                continue
            if mark in (proc / "environ").read_bytes().split(b"\0"):
                os.kill(int(proc.name), signal.SIGKILL)
        except (OSError, ProcessLookupError):
            continue


def _kill_pid_file(pid_file: Path) -> None:
    try:
        pid = int(pid_file.read_text().strip())
    except (OSError, ValueError):
        return
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    for _ in range(100):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    os.kill(pid, signal.SIGKILL)


def test_slurm_sweep_through_submitit_on_a_one_node_cluster(
        tmp_path, mlflow_db_template, slurm_cluster):
    outputs = tmp_path / "outputs"
    outputs.mkdir()
    shutil.copy(mlflow_db_template, outputs / "mlflow.db")
    env = _env(outputs, **slurm_cluster)
    # one CPU and 1 GB per job so that both jobs of the array run at once on 2 cores
    proc = _rodexp(["hydra/launcher=slurm_cpu", "hydra.launcher.cpus_per_task=1",
                    "hydra.launcher.mem_gb=1", *SWEEP], env, tmp_path)
    _check_sweep(env["MLFLOW_TRACKING_URI"])
    # the jobs ran under SLURM: submitit's logs hold the job array's output
    logs = list(outputs.glob("multirun/*/*/.submitit/*_*/*_log.out"))
    assert len(logs) == 2, proc.stdout[-2000:]
    assert all("Job completed successfully" in p.read_text() for p in logs)
