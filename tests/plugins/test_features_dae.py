"""DAE features: determinism, the step budget and its stop reasons, beating PCA on a curved
family, NumPy fast path, files."""

from __future__ import annotations

import json
import timeit

import numpy as np
import pytest

from rodexp import registry
from rodexp.plugins.features.dae import (
    DAEFeatures,
    Plateau,
    fold_state,
    lr_at,
    mlp_forward,
    step_budget,
)
from rodexp.plugins.features.pca import PCAFeatures
from rodexp.plugins.features.serialization import FeaturesFileError
from rodexp.plugins.features.synthetic import curve_family, mean_point_error

torch = pytest.importorskip("torch")

N = 50
QUICK = dict(hidden=[64, 16], steps=150, eval_every=10, progress=False)


@pytest.fixture(scope="module")
def small():
    C, _ = curve_family(600, N, seed=0)
    return C


@pytest.fixture(scope="module")
def quick_bn(small):
    """A short fit WITH BatchNorm (non-trivial running statistics to fold), cosine schedule."""
    return DAEFeatures(p=3, batch_norm=True, lr_schedule="cosine", **QUICK).fit(small)


def test_same_seed_gives_identical_encodings(small):
    a = DAEFeatures(p=2, seed=7, **QUICK).fit(small)
    b = DAEFeatures(p=2, seed=7, **QUICK).fit(small)
    c = DAEFeatures(p=2, seed=8, **QUICK).fit(small)
    np.testing.assert_array_equal(a.encode(small), b.encode(small))
    assert a.history_ == b.history_
    assert not np.allclose(a.encode(small), c.encode(small))


def test_fit_leaves_global_torch_state_alone(small):
    threads = torch.get_num_threads()
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    DAEFeatures(p=2, **{**QUICK, "steps": 5}).fit(small)
    np.testing.assert_array_equal(torch.rand(3).numpy(), expected.numpy())
    assert torch.get_num_threads() == threads


def test_beats_pca_at_p2_on_curved_family():
    # A 2-parameter family whose shapes are a curved 2-D manifold: PCA with p = 2 cannot be
    # exact. Mean error per point on 200 unseen shapes (rod length 300 px), measured:
    # PCA p = 2: 23.6 px. DAE p = 2 with the short schedule below (40 epochs of 2,000
    # shapes, batch 100, lr 3e-3, ~2 s): 1.8 px for seed 0; over seeds 0-2 and lr 3e-3 / 1e-2
    # the worst was 9.1 px. Asserted: DAE below half of PCA (< ~11.8 px).
    C, _ = curve_family(2000, N, seed=0)
    Ct, _ = curve_family(200, N, seed=1)
    pca = PCAFeatures(p=2).fit(C)
    dae = DAEFeatures(
        p=2, hidden=[128, 32], batch_size=100, lr=3e-3, max_epochs=40, progress=False, seed=0
    ).fit(C)
    err_pca = mean_point_error(Ct, pca.decode(pca.encode(Ct)))
    err_dae = mean_point_error(Ct, dae.decode(dae.encode(Ct)))
    assert err_pca > 20.0
    assert err_dae < 0.5 * err_pca, (err_dae, err_pca)


@pytest.mark.parametrize("batch_norm", [False, True])
def test_numpy_fast_path_matches_torch_on_random_weights(batch_norm):
    f = DAEFeatures(p=4, hidden=[32, 16], batch_norm=batch_norm)
    torch.manual_seed(0)
    model = f._build(2 * N)
    for m in model.modules():  # non-trivial BatchNorm statistics and affine parameters
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.uniform_(-1, 1)
            m.running_var.uniform_(0.2, 3)
            m.weight.data.uniform_(0.5, 2)
            m.bias.data.uniform_(-1, 1)
    model.eval()
    x = torch.randn(20, 2 * N)
    with torch.no_grad():
        s_ref = model["encoder"](x)
        c_ref = model["decoder"](s_ref)
    enc, dec = fold_state({k: v.numpy() for k, v in model.state_dict().items()}, [32, 16],
                          batch_norm)
    s = mlp_forward(x.double().numpy(), enc)
    c = mlp_forward(s_ref.double().numpy(), dec)
    np.testing.assert_allclose(s, s_ref.numpy(), atol=1e-5)
    np.testing.assert_allclose(c, c_ref.numpy(), atol=1e-5)


def test_numpy_fast_path_matches_torch_after_fit(quick_bn, small):
    f = quick_bn
    S = f.encode(small)
    np.testing.assert_allclose(S, f.encode_torch(small), atol=1e-5)
    # decode compared on normalised coordinates (what the network outputs)
    np.testing.assert_allclose(f.decode(S) / f.scale_, f.decode_torch(S) / f.scale_, atol=1e-5)


def test_latent_is_in_unit_interval_and_history_is_recorded(quick_bn, small):
    S = quick_bn.encode(small)
    assert S.min() > 0.0 and S.max() < 1.0  # sigmoid latent, Sec. 3.2
    h = quick_bn.history_
    n_eval = QUICK["steps"] // QUICK["eval_every"]
    assert len(h["train_loss"]) == len(h["val_loss"]) == len(h["lr"]) == n_eval
    assert h["step"] == list(range(10, 151, 10))
    assert h["train_loss"][-1] < h["train_loss"][0]
    # cosine decay from lr to lr * lr_final_ratio at the last step
    assert h["lr"][0] < quick_bn.cfg.lr and h["lr"][-1] == pytest.approx(
        quick_bn.cfg.lr * quick_bn.cfg.lr_final_ratio)
    assert all(a > b for a, b in zip(h["lr"], h["lr"][1:], strict=False))
    b = quick_bn.budget_
    assert b["stop_reason"] == "steps" and b["steps"] == b["steps_planned"] == 150
    assert b["best_step"] == h["step"][int(np.argmin(h["val_loss"]))]
    assert b["best_val_loss"] == min(h["val_loss"])
    # 540 training shapes, one batch of 500 and one of 40 per pass: 150 steps = 75 passes
    assert b["n_train"] == 540 and b["n_val"] == 60 and b["epochs"] == pytest.approx(75.0)
    assert quick_bn.best_epoch_ == b["best_epoch"] <= 75.0


def test_normalisation_is_centre_and_one_scale(small):
    f = DAEFeatures(p=2, **{**QUICK, "steps": 1}).fit(small)
    np.testing.assert_allclose(f.mean_, small.mean(axis=0))
    assert f.scale_ == pytest.approx(np.abs(small - small.mean(axis=0)).max())


def test_early_stopping_stops_after_patience_evaluations(small):
    # lr so small that float32 weights never change: no evaluation improves on the first
    f = DAEFeatures(p=2, lr=1e-30, patience=3, **{**QUICK, "steps": 1000}).fit(small)
    assert len(f.history_["val_loss"]) == 4
    assert f.budget_["stop_reason"] == "patience"
    assert f.budget_["steps"] == 40 and f.budget_["best_step"] == 10


def test_max_epochs_caps_the_budget(small):
    # 540 training shapes at batch 500: 2 steps per pass; 3 passes = 6 steps of the 150
    f = DAEFeatures(p=2, max_epochs=3, **QUICK).fit(small)
    assert f.budget_["stop_reason"] == "max_epochs"
    assert f.budget_["steps"] == f.budget_["steps_planned"] == 6
    assert f.budget_["epochs"] == pytest.approx(3.0)
    assert f.history_["step"] == [6]  # the last step is always evaluated


def test_step_budget_and_learning_rate_schedule():
    assert step_budget(4000, None, 100, 500) == 4000
    assert step_budget(4000, 10, 36000, 500) == 720  # 72 batches per pass
    assert step_budget(4000, 10, 1001, 500) == 30  # 500, 500, 1
    assert step_budget(4000, 10, 1001, 500, batch_norm=True) == 20  # a batch of 1 is skipped
    assert lr_at(0, 100, 1e-3, "cosine", 0.01) == pytest.approx(1e-3)
    assert lr_at(99, 100, 1e-3, "cosine", 0.01) == pytest.approx(1e-5)
    assert lr_at(49.5, 100, 1e-3, "cosine", 0.01) == pytest.approx(0.505e-3)
    assert lr_at(37, 100, 1e-3, "constant", 0.01) == 1e-3
    with pytest.raises(ValueError, match="fixed schedules cosine and constant, got 'plateau'"):
        lr_at(1, 10, 1e-3, "plateau", 0.1)


def test_plateau_schedule_reduces_then_stops():
    pl = Plateau(lr=1.0, factor=0.5, patience=2, final_ratio=0.2)
    assert pl.update(10.0) == 1.0  # better
    assert pl.update(9.995) == 1.0  # less than 0.1 % better: a plateau evaluation
    assert pl.update(10.0) == 0.5  # two in a row: lr halved
    assert pl.update(5.0) == 0.5  # better again, the count restarts
    pl.update(5.0)
    assert pl.update(5.0) == 0.25 and not pl.done
    pl.update(5.0)
    assert pl.update(5.0) == 0.25 and pl.done  # 0.125 would be below 1.0 * 0.2


def test_plateau_fit_stops_at_the_smallest_learning_rate(small):
    # lr so small that nothing improves: after each lr_patience evaluations lr is cut by
    # lr_factor, until the next cut would go below lr * lr_final_ratio
    f = DAEFeatures(p=2, lr=1e-30, lr_schedule="plateau", lr_factor=0.1, lr_patience=2,
                    lr_final_ratio=0.01, patience=100, **{**QUICK, "steps": 1000}).fit(small)
    b = f.budget_
    assert b["stop_reason"] == "lr_min"
    # evaluation 1 sets the best; 2-3 plateau (lr / 10), 4-5 (lr / 100), 6-7: would be / 1000
    assert b["steps"] == 70 and b["lr_last"] == pytest.approx(1e-32)
    assert f.history_["lr"][:3] == [1e-30, 1e-30, 1e-30]


def test_no_validation_split(small):
    f = DAEFeatures(p=2, val_fraction=0.0, **{**QUICK, "steps": 30}).fit(small)
    assert np.isnan(f.history_["val_loss"]).all()
    assert len(f.history_["train_loss"]) == 3
    assert f.budget_["n_val"] == 0 and f.budget_["stop_reason"] == "steps"


def test_progress_bar(small, capsys):
    DAEFeatures(p=2, **{**QUICK, "steps": 20, "progress": True}).fit(small)
    assert "fit dae" in capsys.readouterr().err


def test_bad_config_raises():
    with pytest.raises(registry.PluginConfigError, match=r"val_fraction must be in \[0, 1\)"):
        registry.create("features", "dae", val_fraction=1.0)
    with pytest.raises(registry.PluginConfigError, match="hidden must be a non-empty list"):
        registry.create("features", "dae", hidden=[])
    with pytest.raises(registry.PluginConfigError, match="hidden"):
        registry.create("features", "dae", hidden="big")
    with pytest.raises(registry.PluginConfigError, match="lr_schedule must be one of"):
        registry.create("features", "dae", lr_schedule="step")
    with pytest.raises(registry.PluginConfigError, match="steps must be >= 1"):
        registry.create("features", "dae", steps=0)
    with pytest.raises(registry.PluginConfigError, match="max_epochs must be >= 1 or null"):
        registry.create("features", "dae", max_epochs=0)


def test_load_uses_weights_only(quick_bn, tmp_path, monkeypatch):
    path = quick_bn.save(tmp_path / "dae.pt")
    calls = []
    real_load = torch.load

    def spy(*args, **kwargs):
        calls.append(kwargs)
        return real_load(*args, **kwargs)

    monkeypatch.setattr(torch, "load", spy)
    g = DAEFeatures.load(path)
    assert calls and all(kw.get("weights_only") is True for kw in calls)
    np.testing.assert_array_equal(g.encode(np.zeros(2 * N)), quick_bn.encode(np.zeros(2 * N)))
    assert g.history_ == quick_bn.history_


def _rewrite(path, meta_patch=None, state_patch=None, extra=None):
    payload = torch.load(path, weights_only=True)
    meta = json.loads(payload["meta"])
    meta.update(meta_patch or {})
    payload["meta"] = json.dumps(meta)
    payload["state_dict"].update(state_patch or {})
    payload.update(extra or {})
    torch.save(payload, path)


def test_load_refuses_wrong_version(quick_bn, tmp_path):
    path = quick_bn.save(tmp_path / "dae.pt")
    _rewrite(path, meta_patch={"version": 99})
    with pytest.raises(FeaturesFileError, match="version 99 is not supported"):
        DAEFeatures.load(path)


def test_load_refuses_wrong_shape(quick_bn, tmp_path):
    path = quick_bn.save(tmp_path / "dae.pt")
    _rewrite(path, state_patch={"encoder.0.weight": torch.zeros(64, 2 * N - 2)})
    with pytest.raises(FeaturesFileError, match=r"'encoder.0.weight' has shape \(64, 98\), "
                                                 r"expected \(64, 100\)"):
        DAEFeatures.load(path)
    path2 = quick_bn.save(tmp_path / "dae2.pt")
    _rewrite(path2, meta_patch={"config": {**json.loads(json.dumps(quick_bn.cfg.__dict__)),
                                           "batch_norm": False}})
    with pytest.raises(FeaturesFileError, match="does not match the configured architecture"):
        DAEFeatures.load(path2)


class _NotAllowed:
    pass


def test_load_refuses_pickled_objects(quick_bn, tmp_path):
    path = quick_bn.save(tmp_path / "dae.pt")
    _rewrite(path, extra={"payload": _NotAllowed()})
    with pytest.raises(FeaturesFileError, match="weights_only=True"):
        DAEFeatures.load(path)


def test_encode_one_centerline_is_fast(small):
    f = DAEFeatures(p=4, steps=1, progress=False).fit(small)  # default architecture
    c = small[0].reshape(N, 2)
    per_call = min(timeit.repeat(lambda: f.encode(c), number=200, repeat=5)) / 200
    assert per_call < 1e-3  # target 0.1 ms; 10x slack for CI


@pytest.mark.parametrize("bn", [True, False])
def test_npz_file_loads_without_torch_and_encodes_the_same(small, quick_bn, tmp_path, bn):
    """The .npz form (what the feature cache and train_features write) folds the layers with
    NumPy: a job loading a cached DAE does not import torch (issue 17: 2.1 s of a warm job)."""
    import subprocess
    import sys

    f = quick_bn if bn else DAEFeatures(p=3, **QUICK).fit(small)
    path = f.save(tmp_path / "dae")
    assert path.suffix == ".npz"
    code = (
        "import sys, numpy as np\n"
        "from rodexp.plugins.features.dae import DAEFeatures\n"
        f"g = DAEFeatures.load({str(path)!r})\n"
        f"C = np.load({str(tmp_path / 'C.npy')!r})\n"
        f"np.save({str(tmp_path / 'S.npy')!r}, g.encode(C))\n"
        f"np.save({str(tmp_path / 'R.npy')!r}, g.decode(g.encode(C)))\n"
        "print('torch' in sys.modules)\n"
    )
    np.save(tmp_path / "C.npy", small[:50])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out[-1] == "False"  # torch never imported
    # the same float64 folding as after a torch load: equal to rounding
    np.testing.assert_allclose(np.load(tmp_path / "S.npy"), f.encode(small[:50]),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.load(tmp_path / "R.npy"), f.decode(f.encode(small[:50])),
                               rtol=0, atol=1e-10)
    # the torch model is built on demand and agrees; saving again gives the same checksum
    g = DAEFeatures.load(path)
    np.testing.assert_allclose(g.encode_torch(small[:20]), f.encode_torch(small[:20]),
                               atol=1e-6)
    again = g.save(tmp_path / "again")
    assert json.loads(str(np.load(again)["meta"]))["sha256"] == \
        json.loads(str(np.load(path)["meta"]))["sha256"]
    assert g.history_ == f.history_


def test_npz_file_checks_shape_and_checksum(quick_bn, tmp_path):
    path = quick_bn.save(tmp_path / "dae.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    bad = dict(arrays)
    bad["state_dict/encoder.0.weight"] = np.zeros((64, 2 * N - 2), np.float32)
    np.savez(tmp_path / "shape.npz", **bad)
    with pytest.raises(FeaturesFileError, match=r"'encoder.0.weight' has shape \(64, 98\)"):
        DAEFeatures.load(tmp_path / "shape.npz")
    edited = dict(arrays)
    edited["state_dict/decoder.0.bias"] = arrays["state_dict/decoder.0.bias"] + 1e-3
    np.savez(tmp_path / "edited.npz", **edited)
    with pytest.raises(FeaturesFileError, match="checksum mismatch"):
        DAEFeatures.load(tmp_path / "edited.npz")
