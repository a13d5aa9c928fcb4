"""Bad inputs that used to give POOR MESSAGES (issue 19): config errors buried in a Hydra
traceback, file errors that did not name the problem or the file, long runs without any
progress output."""

import json
import time

import numpy as np
import pytest
from mlflow.tracking import MlflowClient

from rodexp import tracking
from rodexp.data import DatasetError, load_dataset, save_dataset
from rodexp.plugins.features.pca import PCAFeatures
from rodexp.plugins.features.serialization import FeaturesFileError, load_features
from rodexp.plugins.tasks import artifacts

# -- config errors: the clear line alone ---------------------------------------------------


@pytest.mark.parametrize("args,words", [
    (["task.servo.max_steps=0", "features=pca"], "servo.max_steps must be >= 1, got 0"),
    (["+estimatr=bfgs"], "did you mean 'estimator'"),
    (["backend.camera.noise_sigma=-5"], "noise_sigma must be in [0, 255], got -5.0"),
    (["task.servo.max_steps=1.5"], "max_steps"),
])
def test_config_error_is_one_clear_line_without_traceback(cli, args, words):
    """Issue: the clear '[rodexp] config error:' line was followed by a full Hydra
    traceback."""
    proc, _ = cli(args)
    assert proc.returncode == 2
    lines = [x for x in proc.stderr.splitlines() if x.strip()]
    assert lines[-1].startswith("[rodexp] config error:") and words in lines[-1], lines
    assert "Traceback" not in proc.stderr and "Error executing job" not in proc.stderr
    assert "HYDRA_FULL_ERROR" not in proc.stderr


def test_an_old_flat_loop_key_says_where_it_went(cli):
    """The loop's settings moved under task.servo (issue 16): the old name is refused and the
    message names the new one."""
    proc, _ = cli(["task.max_steps=5", "features=pca"])
    assert proc.returncode != 0
    last = [x for x in proc.stderr.splitlines() if x.strip()][-1]
    assert "task.max_steps is now task.servo.max_steps" in last, proc.stderr[-2000:]


def test_the_moved_key_hint_is_for_deform_only():
    from rodexp.cli import moved_key_hint

    assert "task.servo.max_steps" in moved_key_hint(["task.max_steps=5"])
    assert "task.servo.refine" in moved_key_hint(["task=deform", "+task.refine=centerline"])
    # landscape and validate_jacobian keep these keys at task level
    assert moved_key_hint(["task=landscape", "task.max_linear_step_m=-1"]) == ""
    assert moved_key_hint(["task=validate_jacobian", "task.jacobian_init.method=x"]) == ""
    assert moved_key_hint(["task.servo.max_steps=5", "task.tol_rel=0.01"]) == ""


def test_full_traceback_with_hydra_full_error(cli):
    proc, _ = cli(["task.servo.max_steps=0"], extra_env={"HYDRA_FULL_ERROR": "1"})
    assert proc.returncode != 0
    assert "[rodexp] config error:" in proc.stderr and "Traceback" in proc.stderr


def test_config_errors_in_a_sweep_fail_their_jobs_and_the_sweep(cli, outputs):
    proc, _ = cli(["-m", "seed=abc,xyz", "features=pca"])
    assert proc.returncode == 1
    assert proc.stderr.count("[rodexp] config error: seed must be an integer") == 2
    assert "Traceback" not in proc.stderr
    client = MlflowClient("sqlite:///" + str(outputs / "mlflow.db"))
    exp = client.get_experiment_by_name("deform")
    parent = client.search_runs([exp.experiment_id])[0]
    assert parent.data.tags[tracking.TAG_KIND] == "sweep"
    assert parent.info.status == "FAILED" and parent.data.tags["rodexp.n_failed"] == "2"


def test_error_inside_the_task_is_one_line_with_the_traceback_in_the_run(cli, outputs):
    bad = outputs / "empty.npz"
    bad.write_bytes(b"")
    proc, _ = cli(["features=pca", f"task.fit.model={bad}", "task.plots=false"])
    assert proc.returncode == 1
    assert f"[rodexp] error: {bad}: cannot read this .npz features file: the file is empty" \
        in proc.stderr
    assert "error.txt" in proc.stderr and "Traceback" not in proc.stderr
    client = MlflowClient("sqlite:///" + str(outputs / "mlflow.db"))
    run = client.search_runs([client.get_experiment_by_name("deform").experiment_id])[0]
    assert run.info.status == "FAILED"
    assert "error.txt" in {a.path for a in client.list_artifacts(run.info.run_id)}


# -- file errors that name the file and the problem ----------------------------------------

@pytest.mark.parametrize("content,words", [
    (b"", "the file is empty (0 bytes)"),
    (b"C,R\n1,2\n", "a text file, not a NumPy .npz archive"),
    ("truncated", "a truncated or damaged .npz archive"),
])
def test_dataset_without_sidecar_says_what_is_wrong(tmp_path, content, words):
    """Issue: an empty, truncated or text .npz with no sidecar said 'dataset file not
    found: X.json'."""
    path = tmp_path / "data.npz"
    if content == "truncated":
        npz, js = save_dataset(tmp_path / "full", np.zeros((30, 10, 2)), np.zeros((30, 2)))
        path.write_bytes(npz.read_bytes()[: npz.stat().st_size // 2])
    else:
        path.write_bytes(content)
    with pytest.raises(DatasetError) as err:
        load_dataset(path)
    msg = str(err.value)
    assert str(path) in msg and words in msg and "data.json" in msg and "missing" in msg


def test_damaged_dataset_with_sidecar_names_the_damage(tmp_path):
    npz, _ = save_dataset(tmp_path / "d", np.zeros((30, 10, 2)), np.zeros((30, 2)))
    npz.write_bytes(npz.read_bytes()[:100])
    with pytest.raises(DatasetError, match=r"d.npz: cannot be read: a truncated or damaged"):
        load_dataset(npz)


def test_model_file_empty_or_crc_bad_names_the_file(tmp_path):
    """Issue: a bare EOFError or BadZipFile without the file's name."""
    empty = tmp_path / "m.npz"
    empty.write_bytes(b"")
    with pytest.raises(FeaturesFileError, match=rf"{empty}: .*the file is empty"):
        load_features(empty)
    f = PCAFeatures(p=2).fit(np.random.default_rng(0).normal(size=(20, 12)))
    path = f.save(tmp_path / "good")
    b = bytearray(path.read_bytes())
    b[len(b) // 3] ^= 0xFF
    bad = tmp_path / "crc.npz"
    bad.write_bytes(bytes(b))
    with pytest.raises(FeaturesFileError, match=rf"{bad}: .*Bad CRC-32"):
        artifacts.load_model_ref(str(bad), tmp_path / "cache")
    empty_pt = tmp_path / "m.pt"
    empty_pt.write_bytes(b"")
    with pytest.raises(FeaturesFileError, match=rf"{empty_pt}: .*the file is empty"):
        load_features(empty_pt)


# -- long runs say where they are ----------------------------------------------------------

def test_a_long_run_prints_progress(outputs, tmp_path, monkeypatch, capsys):
    """Issue: task.servo.max_steps=1e7 (and backend.n_points=1000000) ran with no output."""
    from omegaconf import OmegaConf

    monkeypatch.setenv("RODEXP_PROGRESS_S", "0.3")
    cfg = OmegaConf.create({"task": {"name": "unit"}, "paths": {"output_root": str(outputs)}})
    tr = tracking.start_run(cfg, tmp_path / "run", None)
    time.sleep(0.5)
    before = capsys.readouterr().err
    assert "[rodexp] unit:" in before and "no step logged yet" in before
    for k in range(1, 41):
        tr.log_metrics({"T3": 1.0 / k}, step=k)
    time.sleep(0.5)
    tr.terminate("FINISHED")
    err = capsys.readouterr().err
    assert "step 40, T3 = 0.025" in err and "steps/s" in err


def test_progress_names_where_the_main_thread_is():
    from rodexp import registry
    from rodexp.tracking import _where_main_thread_is

    assert _where_main_thread_is() == "?"  # this test's own frames are not rodexp's

    class Probe:  # built by rodexp.registry.create: that is where the main thread is
        def __init__(self):
            self.where = _where_main_thread_is()

    registry.register("task", "where_probe", Probe, overwrite=True)
    try:
        probe = registry.create("task", "where_probe")
    finally:
        registry.unregister("task", "where_probe")
    assert probe.where == "create"


def test_pending_journal_is_plain_json_lines(outputs, tmp_path):
    from omegaconf import OmegaConf

    cfg = OmegaConf.create({"task": {"name": "unit"}, "paths": {"output_root": str(outputs)}})
    tr = tracking.start_run(cfg, tmp_path / "run", None)
    tr.flush(timeout_s=30)
    tr._uploader.stop()
    tr._write_pending([("terminate", "KILLED")], "KILLED")
    rows = [json.loads(x) for x in (tmp_path / "run" / tracking.PENDING_FILE).read_text()
            .splitlines()]
    assert rows == [{"run_id": tr.run_id, "op": "terminate", "status": "KILLED"}]
