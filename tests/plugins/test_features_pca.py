"""PCA features: exactness on low-rank data, agreement with scikit-learn, files, config."""

from __future__ import annotations

import json
import timeit

import numpy as np
import pytest

from rodexp import registry
from rodexp.plugins.features.pca import PCAFeatures
from rodexp.plugins.features.serialization import FeaturesFileError
from rodexp.plugins.features.synthetic import curve_family, mean_point_error


def rank_k_data(M=300, D=100, k=3, seed=0):
    rng = np.random.default_rng(seed)
    mean = rng.uniform(50, 400, size=D)  # pixel-sized offsets
    basis = np.linalg.qr(rng.normal(size=(D, k)))[0].T  # (k, D) orthonormal
    Z = rng.normal(scale=[40.0, 15.0, 5.0][:k], size=(M, k))
    return mean + Z @ basis


@pytest.mark.parametrize("whiten", [False, True])
def test_rank_k_data_is_recovered_exactly(whiten):
    C = rank_k_data(k=3)
    f = registry.create("features", "pca", p=3, whiten=whiten).fit(C)
    err = np.abs(f.decode(f.encode(C)) - C).max()
    assert err < 1e-10, err  # measured 5e-13 (coordinates up to ~500 px)


def test_fewer_components_than_rank_is_not_exact():
    C = rank_k_data(k=3)
    f = registry.create("features", "pca", p=2).fit(C)
    assert np.abs(f.decode(f.encode(C)) - C).max() > 1.0


@pytest.mark.parametrize("whiten", [False, True])
def test_matches_sklearn(whiten):
    from sklearn.decomposition import PCA

    C, _ = curve_family(500, 30, seed=3)
    f = PCAFeatures(p=4, whiten=whiten).fit(C)
    ref = PCA(n_components=4, whiten=whiten, svd_solver="full").fit(C)
    np.testing.assert_allclose(f.encode(C), ref.transform(C), atol=1e-9)
    S = f.encode(C)
    np.testing.assert_allclose(f.decode(S), ref.inverse_transform(S), atol=1e-9)
    np.testing.assert_allclose(f.components_, ref.components_, atol=1e-12)
    np.testing.assert_allclose(f.explained_variance_ratio_, ref.explained_variance_ratio_)


def test_whitened_features_have_unit_variance():
    C, _ = curve_family(1000, 30, seed=4)
    S = PCAFeatures(p=3, whiten=True).fit(C).encode(C)
    np.testing.assert_allclose(S.var(axis=0, ddof=1), 1.0, rtol=1e-10)
    np.testing.assert_allclose(S.mean(axis=0), 0.0, atol=1e-10)


def test_reconstruction_improves_with_p():
    C, _ = curve_family(2000, 50, seed=0)
    Ct, _ = curve_family(200, 50, seed=1)
    errs = [
        mean_point_error(Ct, (f := PCAFeatures(p=p).fit(C)).decode(f.encode(Ct)))
        for p in (2, 4, 6)
    ]
    # measured: 23.7, 3.0, 0.32 px (rod length 300 px)
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 1.0


def test_p_larger_than_data_raises():
    with pytest.raises(ValueError, match=r"p = 5 needs at least p centerlines"):
        PCAFeatures(p=5).fit(np.random.default_rng(0).normal(size=(4, 20)))


def test_bad_config_raises():
    with pytest.raises(registry.PluginConfigError, match="p must be >= 1"):
        registry.create("features", "pca", p=0)
    with pytest.raises(registry.PluginConfigError, match="did you mean 'whiten'"):
        registry.create("features", "pca", whitten=True)


def _fitted(tmp_path):
    C, _ = curve_family(200, 20, seed=0)
    f = PCAFeatures(p=3).fit(C)
    return f, f.save(tmp_path / "pca"), C


def test_file_is_pickle_free_npz(tmp_path):
    f, path, _ = _fitted(tmp_path)
    assert path.suffix == ".npz"
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
    assert meta["format"] == "rodexp.features" and meta["plugin"] == "pca"
    assert meta["version"] == 1 and meta["n_points"] == 20 and meta["p"] == 3


def _rewrite(path, meta_patch=None, arrays_patch=None):
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays.pop("meta")))
    meta.update(meta_patch or {})
    arrays.update(arrays_patch or {})
    np.savez(path, meta=np.array(json.dumps(meta)), **arrays)


def test_load_refuses_wrong_version(tmp_path):
    _, path, _ = _fitted(tmp_path)
    _rewrite(path, meta_patch={"version": 99})
    msg = r"version 99 is not supported.*reads version\(s\) 1"
    with pytest.raises(FeaturesFileError, match=msg):
        PCAFeatures.load(path)


def test_load_refuses_wrong_shape(tmp_path):
    f, path, _ = _fitted(tmp_path)
    _rewrite(path, arrays_patch={"components": f.components_[:, :-2]})
    msg = r"'components' has shape \(3, 38\), expected \(3, 40\)"
    with pytest.raises(FeaturesFileError, match=msg):
        PCAFeatures.load(path)


def test_load_refuses_other_files(tmp_path):
    bad = tmp_path / "x.npz"
    np.savez(bad, a=np.zeros(3))
    with pytest.raises(FeaturesFileError, match="not a rodexp features file"):
        PCAFeatures.load(bad)
    _, path, _ = _fitted(tmp_path)
    _rewrite(path, meta_patch={"plugin": "dae"})
    with pytest.raises(FeaturesFileError, match="cannot load it as 'pca'"):
        PCAFeatures.load(path)


def test_encode_one_centerline_is_fast():
    C, _ = curve_family(500, 100, seed=0)
    f = PCAFeatures(p=4).fit(C)
    c = C[0].reshape(100, 2)
    per_call = min(timeit.repeat(lambda: f.encode(c), number=200, repeat=5)) / 200
    assert per_call < 1e-3  # measured ~20 us; the target is 0.1 ms, 10x slack for CI
