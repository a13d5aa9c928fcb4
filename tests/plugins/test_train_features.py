"""Task ``train_features``, dataset / model references (artifacts.py) and FitSettings reuse.

Runs in-process on an isolated outputs/ folder and MLflow store (fixture ``outputs``), with a
RunContext built exactly as the CLI builds it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from mlflow.tracking import MlflowClient

from rodexp import cli, registry, tracking
from rodexp.data import load_dataset, save_dataset
from rodexp.plugins.tasks import artifacts
from rodexp.plugins.tasks.common import FitSettings, fitted_features
from rodexp.plugins.tasks.generate import generate_shapes
from rodexp.plugins.tasks.train_features import recon_metrics

N_SHAPES = 600
N_TEST = 100
# measured: PCA p = 4 trained on these 500 shapes gives recon_error = 7.1e-3 m on the 100 test
# shapes (0.8 m rod); the bound leaves ~50% slack
PCA4_BOUND_M = 0.011


@pytest.fixture(scope="module")
def dataset_file(tmp_path_factory) -> Path:
    """600 simulated shapes (paper_sim layout) in the generate format."""
    backend = registry.create("backend", "sim")
    try:
        C, R, E, _ = generate_shapes(backend, N_SHAPES, np.random.default_rng(3))
    finally:
        backend.close()
    npz, _ = save_dataset(tmp_path_factory.mktemp("data") / "dataset", C, R, E,
                          {"task": "test"})
    return npz


def _cfg(overrides: list[str]):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=cli.conf_dir(), version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


class Run:
    """One in-process job: config, MLflow run, RunContext (as rodexp.cli.run builds them)."""

    def __init__(self, outputs: Path, overrides: list[str], name: str) -> None:
        self.cfg = _cfg(overrides)
        cli.validate(self.cfg)
        run_dir = outputs / "runs" / name
        self.tracker = tracking.start_run(self.cfg, run_dir, None)
        self.ctx = tracking.RunContext(self.cfg, run_dir, self.tracker)
        self.run_id = self.tracker.run_id

    def task(self) -> dict:
        try:
            out = self.ctx.create("task").run(self.ctx)
            self.ctx.log_metrics(out)
        except BaseException:
            self.tracker.terminate("FAILED")
            raise
        self.tracker.terminate("FINISHED")
        return out


def _client() -> MlflowClient:
    return MlflowClient(tracking_uri=tracking.tracking_uri())


def _train(outputs, name, *overrides) -> Run:
    """A train_features job; the landscape is off unless an override sets its n_pairs."""
    run = Run(outputs, ["task=train_features", f"task.n_test={N_TEST}", "task.timing_repeats=20",
                        "task.landscape.n_pairs=0", *overrides], name)
    run.out = run.task()
    return run


def _split(C, seed=0):
    order = np.random.default_rng(seed).permutation(len(C))
    return np.sort(order[N_TEST:]), np.sort(order[:N_TEST])


def test_pca_recon_error_model_artifact_and_reuse(outputs, dataset_file):
    run = _train(outputs, "pca", "features=pca", "features.p=4", f"task.dataset={dataset_file}")
    m = _client().get_run(run.run_id).data.metrics
    for key in ("recon_error", "recon_error_rms", "recon_error_max", "train_s", "encode_ms"):
        assert key in m and np.isfinite(m[key]), key
    assert 0 < m["recon_error"] < PCA4_BOUND_M, m["recon_error"]
    assert m["recon_error"] <= m["recon_error_rms"] <= m["recon_error_max"]
    assert m["n_test"] == N_TEST and m["n_train"] == N_SHAPES - N_TEST

    arts = {a.path for a in _client().list_artifacts(run.run_id, "model")}
    assert {"model/meta.json", "model/features.npz"} <= arts
    plots = {a.path for a in _client().list_artifacts(run.run_id, "plots")}
    assert "plots/reconstructions.png" in plots

    # the artifact, loaded by run id, encodes exactly like a PCA refitted on the same split
    C, _, meta = load_dataset(dataset_file)
    C2 = C.reshape(len(C), -1)
    tr, te = _split(C)
    ref = registry.create("features", "pca", p=4).fit(C2[tr])
    loaded, info = artifacts.load_model_ref(f"runs:/{run.run_id}", outputs / "cache")
    assert info["meta"]["dataset"]["sha256"] == meta["sha256"]
    assert info["meta"]["features"]["p"] == 4 and info["meta"]["plugin"] == "pca"
    np.testing.assert_allclose(loaded.encode(C2[te]), ref.encode(C2[te]), rtol=0, atol=1e-12)
    assert recon_metrics(loaded, C2[te])["recon_error"] == pytest.approx(m["recon_error"])

    # FitSettings.model by bare run id and by runs:/ (deform / validate_jacobian path)
    deform = Run(outputs, ["task=deform", "features=dae"], "deform")  # features group ignored
    for ref_text in (run.run_id, f"runs:/{run.run_id}"):
        f, finfo = fitted_features(deform.ctx, FitSettings(model=ref_text))
        assert finfo["features_source"] == "run" and finfo["model_run_id"] == run.run_id
        assert f.plugin_name == "pca"
        np.testing.assert_array_equal(f.encode(C2[te]), loaded.encode(C2[te]))
    # ... and by the downloaded model/ folder and the model file itself
    folder = outputs / "cache" / "mlflow" / run.run_id / "model"
    for ref_text in (str(folder), str(folder / "features.npz")):
        f, finfo = fitted_features(deform.ctx, FitSettings(model=ref_text))
        assert finfo["features_source"] == "file"
        np.testing.assert_array_equal(f.encode(C2[te]), loaded.encode(C2[te]))

    # clear errors for references that are not what they should be
    with pytest.raises(artifacts.ArtifactError, match="MLflow run 1234 not found"):
        fitted_features(deform.ctx, FitSettings(model="1234"))
    with pytest.raises(artifacts.ArtifactError,
                       match=rf"MLflow run {deform.run_id} has no artifact model/: is it a "
                             r"train_features run\? \(its task: deform\)"):
        fitted_features(deform.ctx, FitSettings(model=deform.run_id))
    with pytest.raises(artifacts.ArtifactError, match="is it a generate run"):
        fitted_features(deform.ctx, FitSettings(dataset=run.run_id))
    with pytest.raises(artifacts.ArtifactError, match="neither an existing file"):
        fitted_features(deform.ctx, FitSettings(model="no/such/model.npz"))
    deform.tracker.terminate("FINISHED")


def test_dataset_by_run_id_and_fit_cache(outputs, dataset_file):
    # a generate run in this store holding the dataset as artifacts
    gen = Run(outputs, ["task=generate"], "generate")
    gen.ctx.log_artifact(dataset_file)
    gen.ctx.log_artifact(dataset_file.with_suffix(".json"))
    gen.tracker.terminate("FINISHED")

    run = _train(outputs, "pca_by_run", "features=pca", "features.p=2", "task.plots=false",
                 f"task.dataset=runs:/{gen.run_id}")
    _, _, meta = load_dataset(dataset_file)
    tags = _client().get_run(run.run_id).data.tags
    assert tags["rodexp.dataset_sha256"] == meta["sha256"]
    assert tags["rodexp.dataset_source"] == "run"
    assert (outputs / "cache" / "mlflow" / gen.run_id / "dataset.npz").is_file()

    # FitSettings.dataset: fitted once, then from the cache, whether named by path or run id
    deform = Run(outputs, ["task=deform", "features=pca", "features.p=2"], "deform")
    f1, i1 = fitted_features(deform.ctx, FitSettings(dataset=str(dataset_file)))
    assert i1["features_source"] == "fitted"
    f2, i2 = fitted_features(deform.ctx, FitSettings(dataset=gen.run_id))
    assert i2["features_source"] == "cache" and i2["key"] == i1["key"]
    C = load_dataset(dataset_file)[0].reshape(N_SHAPES, -1)
    np.testing.assert_allclose(f2.encode(C[:5]), f1.encode(C[:5]), atol=1e-12)
    # fitted on every shape of the dataset, not on random motions
    ref = registry.create("features", "pca", p=2).fit(C)
    np.testing.assert_allclose(f1.components_, ref.components_, atol=1e-12)
    # another dataset (different checksum) or the random-motion default: another cache key
    small, _ = save_dataset(outputs / "small", C[:300].reshape(300, -1, 2), np.zeros((300, 2)))
    _, i3 = fitted_features(deform.ctx, FitSettings(dataset=str(small)))
    assert i3["features_source"] == "fitted" and i3["key"] != i1["key"]
    deform.tracker.terminate("FINISHED")


def test_in_process_dataset_is_cached_and_dae_model_roundtrips(outputs):
    # cosine (not the default plateau) so the logged lr curve visibly decays in 2 steps
    common = ["task.n_samples=400", "task.max_epochs=2", "features.progress=false",
              "features.hidden=[32,16]", "features.eval_every=1", "task.landscape.n_pairs=3",
              "features.lr_schedule=cosine"]
    a = _train(outputs, "dae_a", "features=dae", "features.p=2", *common)
    b = _train(outputs, "dae_b", "features=dae", "features.p=4", *common)
    ta = _client().get_run(a.run_id).data.tags
    tb = _client().get_run(b.run_id).data.tags
    assert ta["rodexp.dataset_cache"] == "generated" and tb["rodexp.dataset_cache"] == "cache"
    assert ta["rodexp.dataset_sha256"] == tb["rodexp.dataset_sha256"]
    assert len(list((outputs / "cache" / "datasets").glob("*/dataset.npz"))) == 1
    # the budget: 300 shapes left after the test split, 270 after the 10 % validation split:
    # one batch per pass, so max_epochs = 2 passes end the fit after 2 steps, and say so
    assert b.out["fit_epochs"] == pytest.approx(2.0) and b.out["fit_steps"] == 2
    assert b.out["fit_steps_planned"] == 2 and b.out["fit_stopped_early"] == 0
    assert tb["rodexp.fit_stop_reason"] == "max_epochs"
    # the landscape: paths made once (run a), reused by run b, scores in [0, 1]
    assert ta["rodexp.landscape"] == "generated" and tb["rodexp.landscape"] == "cache"
    assert len(list((outputs / "cache" / "landscape").glob("*.npz"))) == 1
    assert b.out["landscape_n_pairs"] == 3
    for key in ("landscape_monotone", "landscape_monotone_c"):
        assert 0.0 <= b.out[key] <= 1.0
    assert np.isfinite(b.out["landscape_rank_corr"]) and b.out["landscape_rise"] >= 0

    names = {x.path for x in _client().list_artifacts(b.run_id, "model")}
    assert "model/features.npz" in names  # the torch-free form
    plots = {x.path for x in _client().list_artifacts(b.run_id, "plots")}
    assert "plots/training_history.png" in plots
    # loss curves and the learning rate at every evaluation, by gradient step
    for key in ("train_loss", "val_loss", "lr"):
        hist = _client().get_metric_history(b.run_id, key)
        assert [h.step for h in hist] == [1, 2], key
    lrs = [h.value for h in _client().get_metric_history(b.run_id, "lr")]
    assert lrs[0] > lrs[-1] == pytest.approx(0.003 * 0.01)  # cosine decay

    loaded, info = artifacts.load_model_ref(b.run_id, outputs / "cache")
    local = registry.get_class("features", "dae").load(b.ctx.run_dir / "model" / "features.npz")
    npz = Path(info["meta"]["dataset"]["path"])
    C = load_dataset(npz)[0].reshape(400, -1)
    np.testing.assert_array_equal(loaded.encode(C[:20]), local.encode(C[:20]))
    meta = json.loads((b.ctx.run_dir / "model" / "meta.json").read_text())
    assert meta["features"]["max_epochs"] == 2 and meta["dataset"]["source"] == "generated"
    assert meta["training"]["stop_reason"] == "max_epochs" and meta["training"]["steps"] == 2
    # ... and the model file keeps the budget too (inside its history)
    assert local.budget_ == meta["training"]
    assert recon_metrics(loaded, C[:20])["recon_error"] > 0


def test_sweep_summary_table():
    class R:
        def __init__(self, name, p, err):
            self.data = type("D", (), {"params": {"features.name": name, "features.p": str(p)},
                                       "metrics": {"recon_error": err, "train_s": 1.0,
                                                   "encode_ms": 0.05}})()

    cls = registry.get_class("task", "train_features")
    runs = [R("dae", 2, 1.0), R("dae", 4, 0.5), R("dae", 6, 0.7),
            R("pca", 2, 3.0), R("pca", 4, 2.0), R("pca", 6, 0.6)]
    text = cls.sweep_summary(runs)
    assert "| p | DAE recon_error | PCA recon_error |" in text
    assert "| 4 | 0.5 | 2 |" in text
    assert "**no** (PCA is better or equal at p = 6)" in text
    assert "best at p = 4 (**agrees**)" in text
    assert cls.sweep_summary([]) == ""
