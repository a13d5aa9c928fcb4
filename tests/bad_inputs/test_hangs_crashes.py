"""Bad inputs that used to HANG or CRASH (issue 19): a dead tracking server (stalled loop,
Ctrl-C ignored, minutes to fail at start), an unwritable store, a torn recording, --recover
on odd folders, seed=abc, generate on the UR5 backend, a SIGKILLed sweep."""

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from bad_input_helpers import free_port, run_cli
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from rodexp import recovery, tracking

# -- the uploader: never blocks the caller, bounded at the end -----------------------------


class FlakyClient:
    """A stand-in MlflowClient: every call fails like a dead server while ``down`` is set
    (after ``delay_s``), else records what it got."""

    def __init__(self, real, delay_s=0.2):
        self.real, self.delay_s = real, delay_s
        self.down = threading.Event()
        self.calls = []
        self.refuse_params = False

    def _maybe_fail(self):
        if self.down.is_set():
            time.sleep(self.delay_s)
            raise MlflowException("API request to http://127.0.0.1:9/api/2.0/mlflow/runs/log-"
                                  "batch failed with exception ConnectionError: refused")

    def log_batch(self, run_id, metrics=(), params=(), tags=()):
        self._maybe_fail()
        if params and self.refuse_params:
            from mlflow.protos.databricks_pb2 import INVALID_PARAMETER_VALUE

            raise MlflowException("bad param", error_code=INVALID_PARAMETER_VALUE)
        self.calls.append(("batch", len(metrics), len(params), len(tags)))
        return self.real.log_batch(run_id, metrics=list(metrics), params=list(params),
                                   tags=list(tags))

    def __getattr__(self, name):
        def call(*args, **kwargs):
            self._maybe_fail()
            self.calls.append((name,))
            return getattr(self.real, name)(*args, **kwargs)
        return call


def _tracker(outputs, tmp_path, name="run"):
    from omegaconf import OmegaConf

    cfg = OmegaConf.create({"task": {"name": "unit"}, "seed": 0,
                            "paths": {"output_root": str(outputs)}})
    tr = tracking.start_run(cfg, tmp_path / name, None)
    assert tr.flush(timeout_s=30)
    flaky = FlakyClient(tr.client)
    tr._uploader.client = flaky
    return tr, flaky


def test_logging_never_waits_on_a_dead_store_and_the_end_is_bounded(outputs, tmp_path):
    tr, flaky = _tracker(outputs, tmp_path)
    flaky.down.set()
    t0 = time.monotonic()
    for k in range(3000):
        tr.log_metrics({"T3": 1.0 / (k + 1), "u_norm": 0.1}, step=k)
    tr.set_tag("x", "y")
    tr.log_text("hello", "notes.txt")
    spent = time.monotonic() - t0
    lines = (tr.run_dir / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 3000  # the local record is complete at once
    t1 = time.monotonic()
    assert tr.terminate("FINISHED", final_flush_s=0.5) is False
    bounded = time.monotonic() - t1
    pending = [json.loads(x) for x in (tr.run_dir / tracking.PENDING_FILE).read_text()
               .splitlines()]
    assert pending[-1]["op"] == "terminate" and pending[-1]["status"] == "FINISHED"
    assert any(p["op"] == "artifact" and p["local"].endswith("notes.txt") for p in pending)
    assert any(p["op"] == "tags" and p["tags"] == {"x": "y"} for p in pending)
    print(f"3000 steps logged in {spent * 1e3:.1f} ms with a dead store; "
          f"terminate took {bounded:.2f} s")
    assert bounded < 20  # generous: the bound is final_flush_s plus one attempt
    # recovery sends it all once the store is back
    flaky.down.clear()
    res = recovery.recover(tr.run_dir)
    assert res["status"] == "FINISHED" and res["uploaded"] == 6000
    client = MlflowClient(tracking.tracking_uri(outputs))
    run = client.get_run(tr.run_id)
    assert run.data.tags["x"] == "y" and run.info.status == "FINISHED"
    assert len(client.get_metric_history(tr.run_id, "T3")) == 3000
    assert "notes.txt" in {a.path for a in client.list_artifacts(tr.run_id)}
    assert recovery.recover(tr.run_dir)["uploaded"] == 0  # nothing twice


def test_store_that_comes_back_gets_everything_in_order(outputs, tmp_path):
    tr, flaky = _tracker(outputs, tmp_path)
    flaky.down.set()
    for k in range(50):
        tr.log_metrics({"T3": float(k)}, step=k)
    tr.flush(timeout_s=0.5)
    assert tr._uploader.down_since is not None
    flaky.down.clear()
    tr._uploader.wake()
    assert tr.terminate("FINISHED") is True
    hist = MlflowClient(tracking.tracking_uri(outputs)).get_metric_history(tr.run_id, "T3")
    assert sorted(h.step for h in hist) == list(range(50))
    assert not (tr.run_dir / tracking.PENDING_FILE).exists()


def test_a_refused_record_is_dropped_with_a_warning_not_retried_forever(outputs, tmp_path,
                                                                        capsys):
    tr, flaky = _tracker(outputs, tmp_path)
    flaky.refuse_params = True
    tr.log_params({"a": "1"})
    tr.log_metrics({"T3": 1.0}, step=1)
    assert tr.terminate("FINISHED") is True
    assert "did not take a params record" in capsys.readouterr().err
    run = MlflowClient(tracking.tracking_uri(outputs)).get_run(tr.run_id)
    assert run.info.status == "FINISHED" and run.data.metrics["T3"] == 1.0


def test_interrupted_run_flushes_at_most_a_second(outputs, tmp_path):
    tr, flaky = _tracker(outputs, tmp_path)
    flaky.down.set()
    flaky.delay_s = 5.0  # a store that hangs
    tr.log_metrics({"T3": 1.0}, step=1)
    t0 = time.monotonic()
    tr.terminate("KILLED")
    took = time.monotonic() - t0
    assert took < 1.0 + 0.5, took  # INTERRUPT_FLUSH_S, plus slack for a loaded machine
    assert json.loads((tr.run_dir / tracking.PENDING_FILE).read_text().splitlines()[-1]) \
        ["status"] == "KILLED"


# -- the store at start: fail within seconds, naming the URI -------------------------------

def test_unreachable_server_at_start_fails_fast_naming_the_uri(outputs):
    """Issue: http://127.0.0.1:9 took 249 s to fail."""
    uri = f"http://127.0.0.1:{free_port()}"
    proc, took = run_cli(["features=pca"], outputs, uri=uri, timeout=120)
    print(f"unreachable {uri}: exit {proc.returncode} after {took:.1f} s (incl. start-up)")
    assert proc.returncode == 2
    assert uri in proc.stderr and "does not answer" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("case", ["parent_is_a_file", "not_a_database", "folder"])
def test_unusable_sqlite_store_fails_fast_naming_the_uri(tmp_path, case):
    """Issue: an unwritable SQLite folder took 104 s and ended in a raw SQLAlchemy error."""
    if case == "parent_is_a_file":
        (tmp_path / "afile").write_text("x")
        db = tmp_path / "afile" / "mlflow.db"
    elif case == "not_a_database":
        db = tmp_path / "mlflow.db"
        db.write_bytes(b"this is not sqlite" * 100)
    else:
        db = tmp_path / "mlflow.db"
        db.mkdir()
    uri = "sqlite:///" + str(db)
    t0 = time.monotonic()
    with pytest.raises(tracking.TrackingStoreError) as err:
        tracking.check_store(uri)
    assert time.monotonic() - t0 < 5
    assert uri in str(err.value)


def test_unusable_sqlite_store_from_the_command_line(outputs, tmp_path):
    (tmp_path / "afile").write_text("x")
    uri = "sqlite:///" + str(tmp_path / "afile" / "mlflow.db")
    proc, took = run_cli(["features=pca"], outputs, uri=uri, timeout=120)
    assert proc.returncode == 2 and uri in proc.stderr and "Traceback" not in proc.stderr
    assert "[rodexp] tracking error:" in proc.stderr


# -- a dead server mid-run: the loop goes on, Ctrl-C ends it, --recover fills MLflow in ----

def _read_run_dir(proc, timeout=180):
    t0 = time.monotonic()
    while True:
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            raise AssertionError("rodexp ended before printing its run folder")
        m = re.search(r"run folder (\S+)", line)
        if m:
            return Path(m.group(1))
        assert time.monotonic() - t0 < timeout


def _steps(run_dir):
    path = run_dir / "metrics.jsonl"
    return path.read_text().count('"T3"') if path.exists() else 0


def _rate(run_dir, t_from, t_to):
    ts = [r["t"] for r in recovery.read_jsonl(run_dir / "metrics.jsonl")
          if "T3" in r and t_from <= r["t"] <= t_to]
    return (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 2 else float("nan")


@pytest.mark.slow
def test_dead_server_does_not_stall_the_loop_and_sigint_ends_the_run(
        mlflow_server_ctl, outputs):
    """Issue: with the server killed after 12 s, metrics.jsonl stopped growing, one SIGINT
    did not end the run within 150 s."""
    server = mlflow_server_ctl
    server.start()
    env = dict(os.environ, RODEXP_OUTPUT_DIR=str(outputs), MLFLOW_TRACKING_URI=server.url)
    env.pop("HYDRA_FULL_ERROR", None)
    # the camera loop (about 60 steps/s here): few enough steps that --recover below is
    # quick; scripts/bench_tracking measures the rates of the fast direct loop
    proc = subprocess.Popen(
        [sys.executable, "-m", "rodexp", "features=pca", "task.fit.samples=300",
         "backend.observation=image", "centerline=som", "task.servo.max_steps=200000",
         "task.tol_px=1e-30", "task.servo.max_estimator_resets=100000",
         "task.servo.max_bad_frames=1000",
         "task.plots=false"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        cwd=str(outputs.parent))
    try:
        run_dir = _read_run_dir(proc)
        t0 = time.monotonic()
        while _steps(run_dir) < 60:
            assert proc.poll() is None and time.monotonic() - t0 < 120
            time.sleep(0.1)
        time.sleep(1)  # a batch or two reaches the live server
        t_kill = time.time()
        server.kill()
        n_at_kill = _steps(run_dir)
        time.sleep(3)  # (the fewer steps, the faster the --recover below)
        n_after = _steps(run_dir)
        t_int = time.time()
        live, dead = _rate(run_dir, 0, t_kill), _rate(run_dir, t_kill + 0.5, t_int)
        print(f"step rate: live server {live:.0f} steps/s, dead server {dead:.0f} steps/s")
        assert n_after > n_at_kill + 30, (n_at_kill, n_after)  # the loop goes on
        t_sig = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        took = time.monotonic() - t_sig
        print(f"SIGINT to exit: {took:.2f} s")
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert took < 15, took  # generous here; scripts/bench_tracking measures it (about 1.1 s)
    assert proc.returncode == 130, err[-2000:]
    assert "--recover" in err and "interrupted" in err
    pending = (run_dir / tracking.PENDING_FILE).read_text()
    assert '"status": "KILLED"' in pending
    # the server comes back (same store): --recover sends what it missed
    server.start()
    proc2, _ = run_cli(["--recover", str(run_dir)], outputs, uri=server.url, timeout=120)
    assert proc2.returncode == 0, proc2.stderr[-2000:]
    client = MlflowClient(tracking_uri=server.url)
    run_id = json.loads((run_dir / tracking.RUN_FILE).read_text())["run_id"]
    run = client.get_run(run_id)
    assert run.info.status == "KILLED"
    local = {r["step"] for r in recovery.read_jsonl(run_dir / "metrics.jsonl") if "T3" in r}
    remote = {h.step for h in client.get_metric_history(run_id, "T3")}
    assert remote == local
    assert "error.txt" in {a.path for a in client.list_artifacts(run_id)}


# -- replay of a torn recording ------------------------------------------------------------

def _recording(tmp_path):
    from rodexp.plugins.backends.ur5.recording import Recorder

    rec = Recorder(tmp_path / "rec", frames="none")
    for k in range(5):
        rec.log({"step": k, "kind": "apply", "r": [0.0] * 6, "tcp": [[0] * 6, [0] * 6]})
    rec.close()
    return tmp_path / "rec"


def test_torn_last_line_of_a_recording_is_skipped_with_a_warning(tmp_path):
    """Issue: a log.jsonl torn mid-line made replay fail with a bare JSONDecodeError."""
    from rodexp.plugins.backends.ur5.procedures import replay
    from rodexp.plugins.backends.ur5.recording import Recorder, TornRecordingWarning

    folder = _recording(tmp_path)
    log = folder / "log.jsonl"
    log.write_text(log.read_text() + '{"step": 5, "kind": "app')  # a crash mid-write
    with pytest.warns(TornRecordingWarning, match=r"last line \(6\) is incomplete"):
        entries = [e for e, _, _ in replay(folder)]
    assert [e["step"] for e in entries] == [0, 1, 2, 3, 4]
    # recording on into the same folder keeps the torn line a line of its own
    rec = Recorder(folder, frames="none")
    rec.log({"step": 6, "kind": "apply", "r": [0.0] * 6, "tcp": [[0] * 6, [0] * 6]})
    rec.close()
    from rodexp.plugins.backends.ur5.recording import RecordingError, ReplayLog

    with pytest.raises(RecordingError, match=r"line 6 of 7 is not a JSON object"):
        ReplayLog(folder)


def test_damaged_middle_line_names_file_and_line(tmp_path):
    from rodexp.plugins.backends.ur5.recording import RecordingError, ReplayLog

    folder = _recording(tmp_path)
    lines = (folder / "log.jsonl").read_text().splitlines()
    lines[2] = lines[2][:10]
    (folder / "log.jsonl").write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError, match=r"log.jsonl: line 3 of 5"):
        ReplayLog(folder)
    with pytest.raises(RecordingError, match="no such folder"):
        ReplayLog(tmp_path / "nope")


# -- --recover on odd folders ---------------------------------------------------------------

def _killed_run(outputs, run_dir, n=40):
    """A run that died without terminate (as after SIGKILL): RUNNING, last metrics unsent."""
    from omegaconf import OmegaConf

    cfg = OmegaConf.create({"task": {"name": "unit"}, "paths": {"output_root": str(outputs)}})
    tr = tracking.start_run(cfg, run_dir, None)
    tr.flush(timeout_s=30)
    tr._uploader.stop()  # the process "dies": nothing more reaches MLflow
    for k in range(n):
        tr.log_metrics({"T3": float(k)}, step=k + 1)
    tr._jsonl.close()
    return tr.run_id


@pytest.mark.parametrize("name", ["it's here", "say \"hi\" it's", "plain"])
def test_recover_a_folder_with_quotes_in_its_name(outputs, tmp_path, name):
    """Issue: --recover "<dir with ' in its name>" failed on MLflow's filter syntax."""
    run_dir = tmp_path / name / "run"
    run_id = _killed_run(outputs, run_dir)
    (run_dir / tracking.RUN_FILE).unlink()  # an older folder: found by its tag
    res = recovery.recover(run_dir)
    assert res["run_id"] == run_id and res["status"] == "FAILED" and res["uploaded"] == 40
    hist = MlflowClient(tracking.tracking_uri(outputs)).get_metric_history(run_id, "T3")
    assert sorted(h.step for h in hist) == list(range(1, 41))


def test_recover_missing_or_wrong_folder_says_so(cli, tmp_path):
    """Issue: --recover /nonexistent did not say that the folder is missing."""
    proc, _ = cli(["--recover", "/nonexistent/run"])
    assert proc.returncode == 2
    assert "no such folder: /nonexistent/run" in proc.stderr and "Traceback" not in proc.stderr
    (tmp_path / "empty").mkdir()
    with pytest.raises(recovery.RecoveryError, match="neither a run folder"):
        recovery.recover(tmp_path / "empty")
    (tmp_path / "f.txt").write_text("x")
    with pytest.raises(recovery.RecoveryError, match="is a file"):
        recovery.recover(tmp_path / "f.txt")


def test_recover_sweep_dir_closes_a_parent_left_running(outputs, tmp_path):
    """Issue: a SIGKILLed sweep left its parent RUNNING and --recover SWEEP_DIR failed."""
    from types import SimpleNamespace

    from hydra.types import RunMode
    from omegaconf import OmegaConf

    sweep = tmp_path / "multirun" / "s"
    cfg = OmegaConf.create({"task": {"name": "unit"}, "paths": {"output_root": str(outputs)},
                            "hydra": {"sweep": {"dir": str(sweep)},
                                      "overrides": {"task": ["seed=0,1"]}}})
    tracking.SweepCallback().on_multirun_start(cfg)  # then the sweep is SIGKILLed:
    parent = tracking.read_parent(sweep)
    for j in range(2):
        hc = SimpleNamespace(overrides=SimpleNamespace(task=[f"seed={j}"]),
                             mode=RunMode.MULTIRUN, sweep=SimpleNamespace(dir=str(sweep)),
                             job=SimpleNamespace(num=j))
        tr = tracking.start_run(OmegaConf.create({"task": {"name": "unit"}, "seed": j,
                                                  "paths": {"output_root": str(outputs)}}),
                                sweep / str(j), hc)
        tr.log_metrics({"T3": 1.0}, step=1)
        if j == 0:
            tr.terminate("FINISHED")
        else:
            tr.flush(timeout_s=30)
            tr._uploader.stop()
            tr.log_metrics({"T3": 0.5}, step=2)  # never sent
    client = MlflowClient(tracking.tracking_uri(outputs))
    assert client.get_run(parent).info.status == "RUNNING"
    res = recovery.recover(sweep)
    assert res["status"] == "FAILED" and res["n_jobs"] == 2 and res["n_failed"] == 1
    run = client.get_run(parent)
    assert run.info.status == "FAILED" and run.data.tags["rodexp.recovered"] == "true"
    job1 = next(j for j in res["jobs"] if j["job"] == "1")
    assert job1["status"] == "FAILED" and job1["uploaded"] == 1
    assert recovery.recover(sweep)["jobs"][1]["uploaded"] == 0


@pytest.mark.slow
def test_sigkilled_sweep_is_recovered_from_its_folder(outputs):
    env = dict(os.environ, RODEXP_OUTPUT_DIR=str(outputs),
               MLFLOW_TRACKING_URI="sqlite:///" + str(outputs / "mlflow.db"))
    proc = subprocess.Popen(
        [sys.executable, "-m", "rodexp", "-m", "seed=0,1", "features=pca",
         "task.fit.samples=300", "task.servo.max_steps=100000", "task.tol_rel=1e-30",
         "task.plots=false"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=env, cwd=str(outputs.parent))
    try:
        t0 = time.monotonic()
        sweep = None
        while sweep is None:
            line = proc.stdout.readline()
            m = re.search(r"\[rodexp\] sweep (\S+) -> MLflow parent", line)
            if m:
                sweep = Path(m.group(1))
            assert proc.poll() is None and time.monotonic() - t0 < 120
        while _steps(sweep / "0") < 200:
            assert proc.poll() is None and time.monotonic() - t0 < 180
            time.sleep(0.1)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    client = MlflowClient("sqlite:///" + str(outputs / "mlflow.db"))
    parent = tracking.read_parent(sweep)
    assert client.get_run(parent).info.status == "RUNNING"
    proc2, _ = run_cli(["--recover", str(sweep)], outputs)
    assert proc2.returncode == 0, proc2.stderr[-2000:]
    assert client.get_run(parent).info.status == "FAILED"
    run_id = json.loads((sweep / "0" / tracking.RUN_FILE).read_text())["run_id"]
    assert client.get_run(run_id).info.status == "FAILED"
    local = {r["step"] for r in recovery.read_jsonl(sweep / "0" / "metrics.jsonl") if "T3" in r}
    assert {h.step for h in client.get_metric_history(run_id, "T3")} == local


# -- crashes on bad values -----------------------------------------------------------------

def test_seed_abc_names_seed_and_leaves_no_run(cli, outputs):
    """Issue: seed=abc gave 'invalid literal for int()' and left an orphan RUNNING run."""
    proc, _ = cli(["seed=abc", "features=pca"])
    assert proc.returncode == 2
    assert "seed must be an integer" in proc.stderr and "'abc'" in proc.stderr
    assert "Traceback" not in proc.stderr
    client = MlflowClient("sqlite:///" + str(outputs / "mlflow.db"))
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert runs == []


def test_generate_on_the_ur5_backend_says_what_to_use():
    """Issue: task=generate backend=ur5 raised IndexError."""
    from omegaconf import OmegaConf

    from rodexp.plugins.tasks.generate import GenerateError, check_backend

    with pytest.raises(GenerateError, match="needs backend=sim.*collect_dataset"):
        check_backend(OmegaConf.create({"backend": {"name": "ur5"}}))
    check_backend(OmegaConf.create({"backend": {"name": "sim"}}))


def test_generate_on_the_ur5_backend_from_the_command_line(cli):
    proc, _ = cli(["task=generate", "backend=ur5", "task.n_samples=5"])
    assert proc.returncode == 1
    assert "needs backend=sim" in proc.stderr and "IndexError" not in proc.stderr
    assert "Traceback" not in proc.stderr

