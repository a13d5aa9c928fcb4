"""Bad inputs that used to give a SILENTLY WRONG result (issue 19), each now refused or
repaired loudly: corrupted models and feature caches, a model that contradicts the run's
features overrides or is made for another N, a dataset of another N or other units,
unknown top-level keys, impossible camera values, run names that do not say what ran."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from mlflow.tracking import MlflowClient

from rodexp import cli, registry, tracking
from rodexp.data import DatasetError, save_dataset
from rodexp.plugins.features.dae import DAEFeatures
from rodexp.plugins.features.pca import PCAFeatures
from rodexp.plugins.features.serialization import (
    FeaturesFileError,
    UnverifiedFileWarning,
    load_features,
)
from rodexp.plugins.tasks import artifacts
from rodexp.plugins.tasks.common import FitSettings, fitted_features


def xor_bytes(path: Path, n: int, at: float) -> None:
    """Flip every bit of ``n`` bytes starting at fraction ``at`` of the file."""
    b = bytearray(path.read_bytes())
    start = int(len(b) * at)
    for i in range(start, min(start + n, len(b))):
        b[i] ^= 0xFF
    path.write_bytes(bytes(b))


def _curves(M=300, N=50, seed=0):
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 1, N)
    a = rng.normal(size=(M, 3))
    x = s[None, :] + 0.1 * a[:, :1] * np.sin(np.pi * s)[None, :]
    y = a[:, 1:2] * np.sin(np.pi * s)[None, :] + 0.2 * a[:, 2:3] * np.sin(2 * np.pi * s)
    return np.stack([x, y], axis=2).reshape(M, -1)


@pytest.fixture(scope="module")
def dae_file(tmp_path_factory):
    f = DAEFeatures(p=3, hidden=[32, 16], max_epochs=3, progress=False).fit(_curves())
    return f, f.save(tmp_path_factory.mktemp("dae") / "dae.pt")


@pytest.fixture(scope="module")
def pca_file(tmp_path_factory):
    f = PCAFeatures(p=4).fit(_curves())
    return f, f.save(tmp_path_factory.mktemp("pca") / "pca.npz")


# -- models: checksum on every saved file --------------------------------------------------

@pytest.mark.parametrize("at", [0.05, 0.3, 0.6, 0.9, 0.98])
def test_xored_dae_file_is_refused_naming_it(dae_file, tmp_path, at):
    """Issue: XORing 400 bytes of a saved DAE still loaded, ran FINISHED, converged=0."""
    _, path = dae_file
    bad = tmp_path / "bad.pt"
    shutil.copy(path, bad)
    xor_bytes(bad, 400, at)
    with pytest.raises(FeaturesFileError) as err:
        load_features(bad)
    assert str(bad) in str(err.value)
    assert "checksum mismatch" in str(err.value) or "cannot read" in str(err.value)


@pytest.mark.parametrize("at", [0.05, 0.5, 0.95])
def test_xored_pca_file_is_refused_naming_it(pca_file, tmp_path, at):
    _, path = pca_file
    bad = tmp_path / "bad.npz"
    shutil.copy(path, bad)
    xor_bytes(bad, 800, at)
    with pytest.raises(FeaturesFileError, match=str(bad)):
        load_features(bad)


def test_an_edited_array_with_valid_container_is_caught_by_the_checksum(pca_file, tmp_path):
    """A file rewritten with one value changed passes the zip CRCs: only the content hash
    tells."""
    f, path = pca_file
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["mean"] = arrays["mean"].copy()
    arrays["mean"][0] += 1e-9
    edited = tmp_path / "edited.npz"
    np.savez(edited, **arrays)
    with pytest.raises(FeaturesFileError, match="checksum mismatch"):
        PCAFeatures.load(edited)
    # the untouched file loads and encodes exactly as the fitted model
    C = _curves(5)
    np.testing.assert_array_equal(PCAFeatures.load(path).encode(C), f.encode(C))


def test_a_file_without_checksum_loads_with_a_warning(pca_file, tmp_path):
    _, path = pca_file
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays.pop("meta")))
    meta.pop("sha256")
    old = tmp_path / "old.npz"
    np.savez(old, meta=np.array(json.dumps(meta)), **arrays)
    with pytest.warns(UnverifiedFileWarning, match="no checksum"):
        PCAFeatures.load(old)


# -- the feature cache: a bad entry is refitted with a warning -----------------------------

FIT = ["features=pca", "task.fit.samples=150", "task.plots=false"]


def _cache_entry(outputs) -> Path:
    entries = [p for p in (outputs / "cache" / "features").iterdir() if not p.name.startswith(".")]
    assert len(entries) == 1
    return entries[0]


def test_corrupted_cache_entry_is_refitted_with_a_warning(job, outputs, capsys):
    """Issue: after flipping 800 bytes of a cached model the next run used it (another
    final_T3) and was tagged features_source=cache."""
    j = job(FIT, "first")
    f1, info1 = fitted_features(j.ctx, FitSettings(samples=150))
    assert info1["features_source"] == "fitted"
    entry = _cache_entry(outputs)
    assert (entry / artifacts.MANIFEST).is_file()
    artifacts.verify(entry)  # sealed

    j2 = job(FIT, "second")
    _, info2 = fitted_features(j2.ctx, FitSettings(samples=150))
    assert info2["features_source"] == "cache"  # an intact entry is reused

    model = next(p for p in entry.iterdir() if p.name.startswith("model"))
    xor_bytes(model, 800, 0.5)
    capsys.readouterr()
    j3 = job(FIT, "third")
    f3, info3 = fitted_features(j3.ctx, FitSettings(samples=150))
    err = capsys.readouterr().err
    assert info3["features_source"] == "fitted"
    assert "warning" in err and "changed" in err and model.name in err
    artifacts.verify(_cache_entry(outputs))  # the new entry is sealed again
    C = _curves(3, N=int(f1.n_points_))
    np.testing.assert_allclose(f3.encode(C), f1.encode(C), rtol=0, atol=1e-9)  # same fit


def test_cache_entry_without_manifest_or_with_extra_file_is_not_used(job, outputs, capsys):
    j = job(FIT, "a")
    fitted_features(j.ctx, FitSettings(samples=150))
    entry = _cache_entry(outputs)
    (entry / artifacts.MANIFEST).unlink()  # an entry of an older rodexp: unverifiable
    j2 = job(FIT, "b")
    _, info = fitted_features(j2.ctx, FitSettings(samples=150))
    assert info["features_source"] == "fitted"
    assert "no SHA256SUMS" in capsys.readouterr().err
    entry = _cache_entry(outputs)
    (entry / "intruder.npz").write_bytes(b"x")
    with pytest.raises(artifacts.IntegrityError, match="intruder.npz is not in the manifest"):
        artifacts.verify(entry)


# -- a loaded model: its real config, contradictions refused -------------------------------

@pytest.fixture
def pca4_model(outputs):
    """A PCA p = 4 fitted on the default backend's centerlines (N = 100)."""
    from rodexp.data import random_motion_centerlines
    from rodexp.plugins.backends.sim import SimBackend

    backend = SimBackend()
    C, _ = random_motion_centerlines(backend, 120, np.random.default_rng(0), 0.01, 0.1)
    backend.close()
    f = PCAFeatures(p=4).fit(C.reshape(len(C), -1))
    return f.save(outputs / "pca4.npz")


def test_model_contradicting_features_overrides_is_refused(job, pca4_model):
    """Issue: -m features=pca features.p=2,6 task.fit.model=<pca p=4> labelled its rows p=2
    and p=6 with identical results."""
    for overrides, words in ((["features=pca", "features.p=2"], "features.p=2"),
                             (["features=dae"], "features=dae"),
                             (["features=pca", "features.whiten=true"], "features.whiten=True")):
        j = job([*overrides, f"task.fit.model={pca4_model}"], "clash")
        with pytest.raises(artifacts.ArtifactError) as err:
            fitted_features(j.ctx, FitSettings(model=str(pca4_model)))
        assert words in str(err.value) and "p = 4" in str(err.value)


def test_loaded_model_config_is_what_the_run_logs(job, outputs, pca4_model, capsys):
    """No features override: the model wins, it says so, and the params are the model's."""
    j = job([f"task.fit.model={pca4_model}"], "model")  # the features group says dae, p = 4
    f, info = fitted_features(j.ctx, FitSettings(model=str(pca4_model)))
    assert f.p == 4 and info["features_source"] == "file"
    assert "using the model" in capsys.readouterr().out
    j.close()
    run = MlflowClient(tracking.tracking_uri(outputs)).get_run(j.run_id)
    assert run.data.params["features.name"] == "pca"  # not the group's dae
    assert run.data.params["features.whiten"] == "False" and "features.hidden" not in \
        run.data.params
    assert run.data.tags["rodexp.features_config"] == "model"


def test_model_for_another_n_fails_at_load_naming_both(job, pca4_model):
    """Issue: failed late with 'encode got shape (1, 200)'."""
    j = job(["backend.n_points=60", f"task.fit.model={pca4_model}"], "n")
    with pytest.raises(artifacts.ArtifactError, match=r"N = 100 points.*N = 60 "
                                                      r"\(backend.n_points\)"):
        fitted_features(j.ctx, FitSettings(model=str(pca4_model)))


def test_dataset_for_another_n_or_units_fails_at_load(job, outputs):
    C = np.zeros((20, 60, 2))
    npz, _ = save_dataset(outputs / "ds60", C, np.zeros((20, 2)))
    j = job(["features=pca", f"task.fit.dataset={npz}"], "ds")
    with pytest.raises(DatasetError, match=r"N = 60 points.*N = 100 \(backend.n_points\)"):
        fitted_features(j.ctx, FitSettings(dataset=str(npz)))
    # a camera dataset (pixels) for a run in the direct path (metres)
    npz_px, _ = save_dataset(outputs / "px", np.zeros((20, 100, 2)), np.zeros((20, 6)),
                             meta={"centerline_units": "px"})
    with pytest.raises(DatasetError, match="in px, but this run's come from the simulator"):
        fitted_features(j.ctx, FitSettings(dataset=str(npz_px)))


# -- config: unknown top-level keys, impossible camera values ------------------------------

def _compose(overrides):
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=cli.conf_dir(), version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


def test_unknown_top_level_key_is_refused_with_did_you_mean():
    """Issue: +estimatr=bfgs was accepted and logged while r1 ran."""
    with pytest.raises(registry.PluginConfigError, match=r"'estimatr' \(did you mean "
                                                         r"'estimator'\?\)"):
        cli.validate(_compose(["+estimatr=bfgs"]))
    with pytest.raises(registry.PluginConfigError, match="unknown top-level key 'sede'"):
        cli.validate(_compose(["+sede=3"]))
    cli.validate(_compose(["+experiment=paper_table2"]))  # presets add no unknown keys


@pytest.mark.parametrize("key,value", [
    ("noise_sigma", -5.0), ("blur_sigma_px", -1.0), ("gain", 0.0), ("gain", -2.0),
    ("clutter", -3), ("light_gradient", 5.0), ("offset", 400.0), ("rod_thickness_m", 0.0),
    ("marker_radius_m", -0.01), ("tilt_rad", 2.0), ("rod_bgr", [40, 40]),
    ("marker_bgr", [0, 0, 300]), ("occlusion", 1.0), ("noise_sigma", float("nan")),
])
def test_impossible_camera_values_are_refused(key, value):
    with pytest.raises(registry.PluginConfigError, match=key):
        registry.validate_params("backend", "sim", {"camera": {key: value}})


def test_possible_camera_values_are_accepted():
    cfg = registry.validate_params("backend", "sim", {"camera": {
        "noise_sigma": 150.0, "clutter": 500, "occlusion": 0.95, "gain": 0.5,
        "light_gradient": -0.4, "offset": -20.0}})
    assert cfg.camera.noise_sigma == 150.0


# -- runs say what ran ---------------------------------------------------------------------

def test_stand_alone_runs_are_named_by_task_and_overrides():
    """Issue: every stand-alone run was named 'deform' in the MLflow runs table."""
    assert tracking.run_name("deform", ["estimator=bfgs", "controller.H=8"]) == \
        "deform estimator=bfgs controller.H=8"
    assert tracking.run_name("deform", []) == "deform"
    assert tracking.run_name("deform", ["seed=1"], job=3) == "deform #3 seed=1"
    assert len(tracking.run_name("deform", ["x=" + "y" * 400])) == 250


def test_ui_address_opens_the_runs_table():
    a = tracking.ui_address("sqlite:////tmp/x.db", "7", "abc")
    assert a.endswith("http://127.0.0.1:5000/#/experiments/7/runs/abc")
    assert tracking.ui_address("http://lab:5000/", "7") == "http://lab:5000/#/experiments/7/runs"


def test_integral_float_for_an_int_is_that_int_and_a_fraction_is_refused():
    cfg = registry.validate_params("task", "deform",
                                   {"servo": {"max_steps": 1e7}, "fit": {"samples": 2e3}})
    assert cfg.servo.max_steps == 10_000_000 and isinstance(cfg.servo.max_steps, int)
    assert cfg.fit.samples == 2000
    with pytest.raises(registry.PluginConfigError, match="max_steps"):
        registry.validate_params("task", "deform", {"servo": {"max_steps": 1.5}})

