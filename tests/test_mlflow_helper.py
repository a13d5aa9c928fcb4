"""MLflow's client in a helper process (rodexp.tracking.sink, issue 17): a job's record in
MLflow is the same as with the client in the job's process; a helper that dies hands over;
a run the store refuses is reported, with the job's record kept; the mode is checked."""

import json
import os
import subprocess
import sys

from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from rodexp import recovery, tracking
from rodexp.tracking import spawn
from rodexp.tracking.sink import ProcessSink, RemoteError, describe, rebuild

QUICK = ["task.servo.max_steps=12", "task.plots=false"]


def _job(outputs, mode, *args):
    env = dict(os.environ, RODEXP_OUTPUT_DIR=str(outputs), RODEXP_MLFLOW_PROCESS=mode,
               MLFLOW_TRACKING_URI="sqlite:///" + str(outputs / "mlflow.db"))
    env.pop("HYDRA_FULL_ERROR", None)
    return subprocess.run([sys.executable, "-m", "rodexp", *args], capture_output=True,
                          text=True, env=env, timeout=600, cwd=str(outputs.parent))


def _record(client, run):
    """What a run holds, without what differs between any two runs (ids, times, folders)."""
    arts = sorted(a.path for a in client.list_artifacts(run.info.run_id))
    # features_source: the first job installs the packaged fit, the second reads the cache
    tags = {k: v for k, v in run.data.tags.items()
            if k not in ("rodexp.run_dir", "rodexp.features_source")
            and not k.startswith("mlflow.")}
    history = {k: [(m.step, m.value) for m in sorted(
        client.get_metric_history(run.info.run_id, k), key=lambda m: (m.step, m.timestamp))]
        for k in ("T3", "u_norm")}
    metrics = {k: v for k, v in run.data.metrics.items()
               if not k.endswith(("_ms", "_s", "_us"))}  # timings
    return run.info.status, run.data.params, metrics, tags, arts, history


def test_a_job_through_the_helper_records_what_an_in_process_job_does(outputs):
    helper = _job(outputs, "1", *QUICK)
    here = _job(outputs, "0", *QUICK)
    assert helper.returncode == 0 and here.returncode == 0, helper.stderr[-2000:]
    for proc in (helper, here):
        assert proc.stdout.count("[rodexp] MLflow run ") == 1
        assert " FINISHED" in proc.stdout
    client = MlflowClient("sqlite:///" + str(outputs / "mlflow.db"))
    exp = client.get_experiment_by_name("deform")
    runs = client.search_runs([exp.experiment_id], order_by=["attributes.start_time ASC"])
    assert len(runs) == 2
    a, b = (_record(client, r) for r in runs)
    assert a[0] == "FINISHED" and len(a[5]["T3"]) == 12
    for x, y in zip(a, b, strict=True):
        assert x == y  # status, params, metrics, tags, artifacts, per-step metrics
    for run in runs:  # mlflow_run.json names the run (rodexp --recover reads it)
        run_dir = run.data.tags["rodexp.run_dir"]
        saved = json.loads(open(os.path.join(run_dir, tracking.RUN_FILE)).read())
        assert saved["run_id"] == run.info.run_id


def _cfg(outputs):
    return OmegaConf.create({"task": {"name": "unit"}, "seed": 0,
                             "paths": {"output_root": str(outputs)}})


def test_a_helper_that_dies_hands_over_to_this_process(outputs, tmp_path, capsys):
    sink = ProcessSink(spawn.popen(sql=True))
    tr = tracking.start_run(_cfg(outputs), tmp_path / "run", None, sink=sink)
    for k in range(5):
        tr.log_metrics({"T3": 1.0 / (k + 1)}, step=k)
    assert tr.flush(timeout_s=120) and not sink.in_process
    run_id = tr.run_id
    sink.proc.kill()
    sink.proc.wait()
    for k in range(5, 10):
        tr.log_metrics({"T3": 1.0 / (k + 1)}, step=k)
    tr.set_tag("after", "the helper")
    assert tr.terminate("FINISHED") is True
    assert sink.in_process and "MLflow helper process ended" in capsys.readouterr().err
    client = MlflowClient(tracking.tracking_uri(outputs))
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED" and run.data.tags["after"] == "the helper"
    assert sorted(m.step for m in client.get_metric_history(run_id, "T3")) == list(range(10))


def test_a_run_the_store_refuses_is_reported_and_the_job_keeps_its_record(outputs):
    client = MlflowClient("sqlite:///" + str(outputs / "mlflow.db"))
    client.delete_experiment(client.create_experiment("deform"))  # runs are refused there
    helper = _job(outputs, "1", *QUICK)
    assert helper.returncode == 2, helper.stderr[-2000:]
    last = [x for x in helper.stderr.splitlines() if x.strip()][-1]
    assert last.startswith("[rodexp] tracking error:") and "must be in the 'active' state" in last
    assert "Traceback" not in helper.stderr
    run_dir = next((outputs / "runs").glob("*/*_deform"))
    steps = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert len([r for r in steps if "T3" in r and "step" in r]) == 12  # the job ran
    assert (run_dir / "config.yaml").is_file() and not (run_dir / tracking.RUN_FILE).exists()
    assert f"rodexp --recover {run_dir}" in helper.stderr
    here = _job(outputs, "0", *QUICK)  # in the job's process: refused before the task
    assert here.returncode == 2 and "[rodexp] tracking error:" in here.stderr
    exp_id = client.get_experiment_by_name("deform").experiment_id
    assert client.search_runs([exp_id]) == []
    client.restore_experiment(exp_id)  # the store takes runs again: --recover creates it
    result = recovery.recover(run_dir)
    run = client.get_run(result["run_id"])
    assert run.info.status == "FINISHED" and run.data.params["task.servo.max_steps"] == "12"
    assert len(client.get_metric_history(run.info.run_id, "T3")) == 12
    assert "config.yaml" in {a.path for a in client.list_artifacts(run.info.run_id)}


class _Silent:
    """A helper that never answers (hung): pipes like the real one's."""

    @staticmethod
    def popen():
        return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE)


def test_a_job_killed_before_its_run_exists_is_recovered(outputs, tmp_path):
    sink = ProcessSink(_Silent.popen())
    tr = tracking.start_run(_cfg(outputs), tmp_path / "run", None, sink=sink)
    for k in range(7):
        tr.log_metrics({"T3": 1.0 / (k + 1)}, step=k + 1)
    tr.log_metrics({"steps": 7.0})
    tr._uploader.stop()  # the process dies (SIGKILL): no terminate, no pending file
    sink.close(wait_s=0)  # and with it the helper's pipes (nothing is sent from here)
    assert not (tr.run_dir / tracking.RUN_FILE).exists()
    assert (tr.run_dir / tracking.CREATE_FILE).is_file()
    result = recovery.recover(tr.run_dir)
    client = MlflowClient(tracking.tracking_uri(outputs))
    run = client.get_run(result["run_id"])
    assert run.info.status == "FAILED" and run.data.tags["rodexp.recovered"] == "true"
    assert run.data.tags["rodexp.run_dir"] == str(tr.run_dir) and run.data.params["seed"] == "0"
    assert sorted(m.step for m in client.get_metric_history(run.info.run_id, "T3")) == \
        list(range(1, 8))
    assert {"config.yaml", "environment"} <= {a.path for a in
                                              client.list_artifacts(run.info.run_id)}
    assert recovery.recover(tr.run_dir)["uploaded"] == 0  # once only


def test_a_hung_helper_does_not_hold_up_an_interrupted_job(outputs, tmp_path, monkeypatch):
    import time

    sink = ProcessSink(_Silent.popen())
    tr = tracking.start_run(_cfg(outputs), tmp_path / "run", None, sink=sink)
    tr.log_metrics({"T3": 0.5}, step=1)
    t0 = time.monotonic()
    assert tr.terminate("KILLED") is False
    assert time.monotonic() - t0 < 5  # 1 s for MLflow, 0.5 s for the helper, then it is killed
    assert sink.proc.wait(timeout=10) != 0
    pending = [json.loads(x) for x in (tr.run_dir / tracking.PENDING_FILE).read_text()
               .splitlines()]
    assert {"run_id": None, "op": "terminate", "status": "KILLED"} in pending
    client = MlflowClient(tracking.tracking_uri(outputs))
    exp = client.get_experiment_by_name("unit")
    before = client.search_runs([exp.experiment_id]) if exp is not None else []
    elsewhere = tmp_path / "elsewhere"  # --recover from another folder: the job's own store
    monkeypatch.setenv("RODEXP_OUTPUT_DIR", str(elsewhere))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "sqlite:///" + str(elsewhere / "mlflow.db"))
    result = recovery.recover(tr.run_dir)
    assert client.get_run(result["run_id"]).info.status == "KILLED"
    assert result["run_id"] not in {r.info.run_id for r in before}  # created only now
    assert result["status"] == "KILLED" and result["uploaded"] == 1


def test_the_mode_is_checked_and_names_the_allowed_values(outputs):
    proc = _job(outputs, "sometimes", *QUICK)
    assert proc.returncode == 2
    last = [x for x in proc.stderr.splitlines() if x.strip()][-1]
    assert "RODEXP_MLFLOW_PROCESS='sometimes'" in last and "auto, 1 or 0" in last


def test_which_commands_get_a_helper(monkeypatch):
    monkeypatch.setenv(spawn.MODE_ENV, "1")
    assert spawn.wanted([]) and spawn.wanted(["estimator=bfgs"])
    for argv in (["-m", "seed=0,1"], ["--multirun"], ["--cfg", "job"], ["--recover", "x"]):
        assert not spawn.wanted(argv)
    monkeypatch.setenv(spawn.MODE_ENV, "0")
    assert not spawn.wanted([])
    monkeypatch.setenv(spawn.MODE_ENV, "auto")
    assert "mlflow" in sys.modules and not spawn.wanted([])  # this process has MLflow
    monkeypatch.delenv(spawn.MODE_ENV)
    assert spawn.mode() == "auto"
    assert spawn.uses_sql(None) and spawn.uses_sql("sqlite:////x/mlflow.db")
    assert spawn.uses_sql("postgresql+psycopg2://h/db") and not spawn.uses_sql("http://h:5000")


def test_errors_come_back_as_what_the_uploader_classifies():
    from mlflow.exceptions import MlflowException
    from mlflow.protos.databricks_pb2 import INVALID_PARAMETER_VALUE

    refused = rebuild(describe(MlflowException("bad value", error_code=INVALID_PARAMETER_VALUE)))
    assert isinstance(refused, RemoteError) and refused.error_code == "INVALID_PARAMETER_VALUE"
    assert isinstance(rebuild(describe(FileNotFoundError("gone"))), FileNotFoundError)
    assert isinstance(rebuild(describe(tracking.TrackingStoreError("no"))),
                      tracking.TrackingStoreError)
    busy = rebuild(describe(RuntimeError("database is locked")))
    assert "locked" in str(busy) and not hasattr(busy, "error_code")  # retried, not dropped


def test_an_unused_helper_is_stopped_at_once_and_a_used_one_ends_by_itself(outputs, tmp_path):
    unused = ProcessSink(spawn.popen(sql=True))
    unused.close()  # a config error: the helper has nothing to send
    assert unused.proc.wait(timeout=10) != 0  # killed, not left importing MLflow
    used = ProcessSink(spawn.popen(sql=True))
    tr = tracking.start_run(_cfg(outputs), tmp_path / "run", None, sink=used)
    assert tr.terminate("FINISHED") is True
    assert used.proc.wait(timeout=30) == 0  # its input closed: it ended on its own


class _FlakyCreate:
    """A sink whose first create_run fails as a store that is away; it records the calls."""

    def __init__(self):
        self.calls = []

    def create_run(self, **kwargs):
        self.calls.append(("create",))
        if len(self.calls) == 1:
            raise ConnectionError("connection refused")
        return "1", "run-1"

    def log_batch(self, run_id, metrics=(), params=(), tags=()):
        self.calls.append(("batch", run_id))

    def set_terminated(self, run_id, status):
        self.calls.append(("terminate", run_id, status))

    def close(self, wait_s=0.0):
        pass


def test_a_killed_status_goes_first_but_never_before_the_run_exists():
    import time

    from rodexp.tracking.uploader import Uploader

    sink = _FlakyCreate()
    up = Uploader(sink, "test:", None, 60.0, 500)
    up.put([("create", {})], urgent=True)
    t0 = time.monotonic()
    while up.down_since is None:  # the first attempt failed: create is queued again
        assert time.monotonic() - t0 < 10
        time.sleep(0.01)
    up.put([("params", [("a", "1")])])
    up.put([("terminate", "KILLED")], urgent=True, first=True)
    up.wake()
    while not up.idle():
        assert time.monotonic() - t0 < 20
        time.sleep(0.01)
    up.stop()
    assert sink.calls == [("create",), ("create",), ("terminate", "run-1", "KILLED"),
                          ("batch", "run-1")]
