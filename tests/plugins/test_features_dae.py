"""DAE features: determinism, beating PCA on a curved family, NumPy fast path, files."""

from __future__ import annotations

import json
import timeit

import numpy as np
import pytest

from rodexp import registry
from rodexp.plugins.features.dae import DAEFeatures, fold_sequential, mlp_forward
from rodexp.plugins.features.pca import PCAFeatures
from rodexp.plugins.features.serialization import FeaturesFileError
from rodexp.plugins.features.synthetic import curve_family, mean_point_error

torch = pytest.importorskip("torch")

N = 50
QUICK = dict(hidden=[64, 16], max_epochs=15, progress=False)


@pytest.fixture(scope="module")
def small():
    C, _ = curve_family(600, N, seed=0)
    return C


@pytest.fixture(scope="module")
def quick_bn(small):
    """A short fit WITH BatchNorm (non-trivial running statistics to fold)."""
    return DAEFeatures(p=3, batch_norm=True, **QUICK).fit(small)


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
    DAEFeatures(p=2, **{**QUICK, "max_epochs": 2}).fit(small)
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
    s = mlp_forward(x.double().numpy(), fold_sequential(model["encoder"]))
    c = mlp_forward(s_ref.double().numpy(), fold_sequential(model["decoder"]))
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
    assert len(h["train_loss"]) == len(h["val_loss"]) == QUICK["max_epochs"]
    assert h["train_loss"][-1] < h["train_loss"][0]
    assert 0 <= quick_bn.best_epoch_ < QUICK["max_epochs"]
    assert quick_bn.best_epoch_ == int(np.argmin(h["val_loss"]))


def test_normalisation_is_centre_and_one_scale(small):
    f = DAEFeatures(p=2, **{**QUICK, "max_epochs": 1}).fit(small)
    np.testing.assert_allclose(f.mean_, small.mean(axis=0))
    assert f.scale_ == pytest.approx(np.abs(small - small.mean(axis=0)).max())


def test_early_stopping_stops_after_patience_epochs(small):
    # lr so small that float32 weights never change: no epoch improves on the first
    f = DAEFeatures(p=2, lr=1e-30, patience=3, **{**QUICK, "max_epochs": 100}).fit(small)
    assert len(f.history_["val_loss"]) == 4
    assert f.best_epoch_ == 0


def test_no_validation_split(small):
    f = DAEFeatures(p=2, val_fraction=0.0, **{**QUICK, "max_epochs": 3}).fit(small)
    assert np.isnan(f.history_["val_loss"]).all()
    assert len(f.history_["train_loss"]) == 3


def test_progress_bar(small, capsys):
    DAEFeatures(p=2, **{**QUICK, "max_epochs": 2, "progress": True}).fit(small)
    assert "fit dae" in capsys.readouterr().err


def test_bad_config_raises():
    with pytest.raises(registry.PluginConfigError, match=r"val_fraction must be in \[0, 1\)"):
        registry.create("features", "dae", val_fraction=1.0)
    with pytest.raises(registry.PluginConfigError, match="hidden must be a non-empty list"):
        registry.create("features", "dae", hidden=[])
    with pytest.raises(registry.PluginConfigError, match="hidden"):
        registry.create("features", "dae", hidden="big")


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
    f = DAEFeatures(p=4, max_epochs=1, progress=False).fit(small)  # default architecture
    c = small[0].reshape(N, 2)
    per_call = min(timeit.repeat(lambda: f.encode(c), number=200, repeat=5)) / 200
    assert per_call < 1e-3  # target 0.1 ms; 10x slack for CI
