"""Contract suite for every registered ``features`` plugin (DESIGN.md).

``fit(C) -> self``, ``encode(C) -> (M, p)``, ``decode(S) -> (M, 2N)``, C of shape (M, 2N);
single centerlines (2N,) / (N, 2) encode to (p,); clear errors for unfitted models, wrong
shapes and NaN / inf; save / load round trip; cheap module import.

Data: the 2-parameter family of smooth curves in ``rodexp.plugins.features.synthetic``
(N = 50 points, rod length 300 px, tangent angle up to ~2 rad), 2,000 training shapes and 200
unseen test shapes.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rodexp import registry
from rodexp.interfaces import Features
from rodexp.plugins.features.synthetic import curve_family, mean_point_error

NAMES = registry.available("features")
N = 50
P = 4
# Parameters that keep a fit short in tests, applied only where the plugin's Config has them.
FAST = {"max_epochs": 80, "patience": 10, "progress": False}
# Mean error per point on unseen shapes at p = 4, for a 300 px rod: 1.7 % of its length.
# Measured: pca 3.07 px; dae 1.76 px (80 epochs on 2,000 shapes, ~4 s).
RECON_BOUND_PX = 5.0


def make(name: str, **params):
    fields = {f.name for f in dataclasses.fields(registry.config_schema("features", name))}
    fast = {k: v for k, v in FAST.items() if k in fields}
    return registry.create("features", name, p=P, **{**fast, **params})


@pytest.fixture(scope="module")
def data():
    C, _ = curve_family(2000, N, seed=0)
    C_test, _ = curve_family(200, N, seed=1)
    return C, C_test


@pytest.fixture(scope="module", params=NAMES)
def fitted(request, data):
    f = make(request.param)
    returned = f.fit(data[0])
    return request.param, f, returned


def test_some_features_are_registered():
    assert {"pca", "dae"} <= set(NAMES)


def test_fit_returns_self(fitted):
    _, f, returned = fitted
    assert returned is f
    assert isinstance(f, Features)


def test_p_and_learned_attributes(fitted):
    name, f, _ = fitted
    assert f.p == P
    assert f.n_points_ == N
    assert make(name).n_points_ is None  # unfitted: learned attributes absent


def test_encode_decode_shapes(fitted, data):
    _, f, _ = fitted
    C = data[1][:7]
    S = f.encode(C)
    assert S.shape == (7, P) and S.dtype == np.float64
    assert f.decode(S).shape == (7, 2 * N)
    # one centerline: flat (2N,) or points (N, 2) -> (p,), same values as in a batch
    s_flat = f.encode(C[0])
    s_pts = f.encode(C[0].reshape(N, 2))
    assert s_flat.shape == (P,) and s_pts.shape == (P,)
    np.testing.assert_allclose(s_flat, S[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(s_flat, s_pts)
    assert f.decode(s_flat).shape == (2 * N,)
    # unflattened batch (M, N, 2)
    np.testing.assert_array_equal(f.encode(C.reshape(7, N, 2)), S)
    # integer pixel coordinates are accepted
    assert f.encode(np.rint(C).astype(int)).shape == (7, P)


def test_encode_does_not_modify_input(fitted, data):
    _, f, _ = fitted
    C = data[1][:5].copy()
    before = C.copy()
    f.encode(C)
    f.decode(f.encode(C))
    np.testing.assert_array_equal(C, before)


def test_reconstruction_on_unseen_shapes(fitted, data):
    name, f, _ = fitted
    C_test = data[1]
    err = mean_point_error(C_test, f.decode(f.encode(C_test)))
    assert err < RECON_BOUND_PX, f"{name}: mean error per point {err:.3f} px"


def test_encode_before_fit_raises(fitted, data):
    name, _, _ = fitted
    f = make(name)
    msg = rf"features '{name}' is not fitted: call fit\(C\) first"
    with pytest.raises(RuntimeError, match=msg):
        f.encode(data[1][0])
    with pytest.raises(RuntimeError, match="not fitted"):
        f.decode(np.zeros(P))


def test_nan_and_inf_raise(fitted, data):
    name, f, _ = fitted
    C = data[1][:3].copy()
    C[1, 4] = np.nan
    with pytest.raises(ValueError, match=r"1 NaN .*only finite values are allowed"):
        f.encode(C)
    with pytest.raises(ValueError, match="NaN"):
        make(name).fit(np.vstack([data[0][:50], C]))
    S = np.zeros((2, P))
    S[0, 0] = np.inf
    with pytest.raises(ValueError, match="1 inf"):
        f.decode(S)


def test_wrong_shapes_raise(fitted, data):
    name, f, _ = fitted
    C = data[1][:3]
    with pytest.raises(ValueError, match=rf"allowed: \(M, {2 * N}\)"):
        f.encode(C[:, :-2])
    with pytest.raises(ValueError, match="allowed"):
        f.encode(C[0, :-1])
    with pytest.raises(ValueError, match=rf"allowed: \(M, {P}\)"):
        f.decode(np.zeros((3, P + 1)))
    with pytest.raises(ValueError, match="real numbers"):
        f.encode(np.array(["a"] * 2 * N))
    with pytest.raises(ValueError, match=r"\(M, 2N\)"):
        make(name).fit(np.zeros(2 * N))
    with pytest.raises(ValueError, match="even number"):
        make(name).fit(np.zeros((10, 2 * N + 1)))


def test_save_load_round_trip(fitted, data, tmp_path):
    from rodexp.plugins.features.serialization import load_features

    name, f, _ = fitted
    path = f.save(tmp_path / f"{name}_model")
    g = type(f).load(path)
    C = data[1]
    np.testing.assert_array_equal(g.encode(C), f.encode(C))
    np.testing.assert_array_equal(g.decode(f.encode(C)), f.decode(f.encode(C)))
    assert g.cfg == f.cfg
    h = load_features(path)
    assert type(h) is type(f) and h.plugin_name == name
    np.testing.assert_array_equal(h.encode(C), f.encode(C))


def test_save_before_fit_raises(fitted, tmp_path):
    name, _, _ = fitted
    with pytest.raises(RuntimeError, match="not fitted"):
        make(name).save(tmp_path / "x")


def test_module_import_is_cheap(fitted):
    """Loading the plugin class (what discovery does) imports neither torch nor sklearn."""
    name, _, _ = fitted
    code = (
        "import sys; from rodexp import registry; "
        f"registry.get_class('features', {name!r}); "
        "bad = [m for m in ('torch', 'sklearn') if m in sys.modules]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


VALID = [(2 * N,), (N, 2), (3, 2 * N), (3, N, 2), (0, 2 * N)]


def expected_shape(shape):
    """The documented output shape of encode for an input shape, or None if not allowed."""
    if shape in [(2 * N,), (N, 2)]:
        return (P,)
    if (len(shape) == 2 and shape[1] == 2 * N) or (len(shape) == 3 and shape[1:] == (N, 2)):
        return (shape[0], P)
    return None


@settings(max_examples=40, deadline=None)
@given(shape=st.one_of(
    st.sampled_from(VALID),
    st.lists(st.integers(0, 2 * N + 2), min_size=0, max_size=3).map(tuple),
))
def test_any_shape_gives_result_or_clear_error(fitted, shape):
    """encode returns the documented shape or fails with a ValueError naming what is allowed."""
    _, f, _ = fitted
    x = np.full(shape, 100.0)
    if expected_shape(shape) is not None:
        assert f.encode(x).shape == expected_shape(shape)
    else:
        with pytest.raises(ValueError, match="allowed"):
            f.encode(x)
