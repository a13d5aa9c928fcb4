"""The feature-error landscape (plugins/features/landscape.py): scores on hand-made paths,
path files, and straight paths on the simulator that reproduce deform's targets."""

from __future__ import annotations

import numpy as np
import pytest

from rodexp import registry
from rodexp.plugins.features import landscape as ls

N = 20


class _Linear:
    """Features s = W c: a linear map (PCA-like)."""

    def __init__(self, W: np.ndarray) -> None:
        self.W = W

    def encode(self, C: np.ndarray) -> np.ndarray:
        return np.asarray(C).reshape(len(C), -1) @ self.W.T


class _Folded:
    """Features that fold the path onto itself: s = (cos(w t), sin(w t)) with t the
    coordinate of c along one direction, so shapes far apart get the same features."""

    def __init__(self, direction: np.ndarray, w: float) -> None:
        self.d, self.w = direction, w

    def encode(self, C: np.ndarray) -> np.ndarray:
        t = np.asarray(C).reshape(len(C), -1) @ self.d
        return np.stack([np.cos(self.w * t), np.sin(self.w * t)], axis=1)


def _line_paths(n_paths: int = 5, K: int = 30, seed: int = 0) -> tuple[ls.Paths, np.ndarray]:
    """Straight lines in shape space from c0 to c*: c_k = c* + (1 - k / K) v."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=2 * N)
    v /= np.linalg.norm(v)
    paths = []
    for _ in range(n_paths):
        c_star = rng.normal(size=2 * N)
        a = rng.uniform(0.5, 1.0)
        paths.append(np.array([c_star + a * (1 - k / K) * v for k in range(K + 1)])
                     .reshape(K + 1, N, 2))
    return ls.Paths(np.zeros((n_paths, 2)), np.ones((n_paths, 2)), paths), v


def test_largest_rise_and_monotone_on_sequences():
    assert ls.largest_rise([4.0, 3.0, 2.0, 0.0]) == 0.0
    assert ls.is_monotone([4.0, 3.0, 3.0, 0.0])
    # down to 1, up to 3 (a ridge 2 high), down to 0: rise 2 / e_0 = 0.5
    assert ls.largest_rise([4.0, 1.0, 3.0, 0.0]) == pytest.approx(0.5)
    assert not ls.is_monotone([4.0, 1.0, 3.0, 0.0])
    # a rise below rise_tol x e_0 is noise
    assert ls.is_monotone([1.0, 0.5, 0.5 + 0.5e-3, 0.0], tol=1e-3)
    assert not ls.is_monotone([1.0, 0.5, 0.5 + 2e-3, 0.0], tol=1e-3)


def test_linear_features_keep_the_landscape_of_shape_space():
    paths, v = _line_paths()
    rng = np.random.default_rng(1)
    W = rng.normal(size=(4, 2 * N))
    m = ls.landscape_metrics(_Linear(W), paths, per_pair=True)
    # along a straight line in c, ||W (c_k - c*)|| = (1 - k / K) a ||W v||: monotone
    assert m["monotone"] == 1.0 and m["monotone_c"] == 1.0
    assert m["rise"] == 0.0
    assert m["rank_corr"] == pytest.approx(1.0, abs=1e-12)
    assert m["n_pairs"] == 5 and len(m["pairs"]) == 5


def test_folded_features_are_caught():
    paths, v = _line_paths()
    # t runs over an interval of length a in [0.5, 1]: w = 4 pi folds it at least once
    m = ls.landscape_metrics(_Folded(v, 4 * np.pi), paths, per_pair=True)
    assert m["monotone_c"] == 1.0  # the shapes themselves approach the target steadily
    assert m["monotone"] == 0.0  # ... the features do not
    assert m["rise"] > 0.5
    assert m["rank_corr"] < 0.5
    assert not any(p["monotone"] for p in m["pairs"])


def test_visibility_of_a_linear_map():
    G = np.random.default_rng(0).normal(size=(2 * N, 3))
    # J = a G (a scaled isometry): every direction seen alike
    assert ls._visibility(2.5 * G, G) == pytest.approx(1.0)
    # orthonormal directions of shape change, one seen 10 times less than the others:
    # sqrt(lambda_min / lambda_max) = 1 / 10
    Q = np.linalg.qr(G)[0]
    assert ls._visibility(Q @ np.diag([1.0, 1.0, 0.1]), Q) == pytest.approx(0.1)
    assert ls._visibility(G[:, :2] @ np.ones((2, 3)), G) < 1e-7  # rank 1 of 3


def test_paths_file_round_trip(tmp_path):
    paths, _ = _line_paths(3, K=7)
    paths.C[1] = paths.C[1][:4]  # paths of different lengths
    f = ls.save_paths(tmp_path / "sub" / "paths.npz", paths)
    back = ls.load_paths(f)
    assert len(back) == 3 and [len(c) for c in back.C] == [8, 4, 8]
    for a, b in zip(paths.C, back.C, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(back.r_star, paths.r_star)
    assert not list((tmp_path / "sub").glob(".*tmp*"))  # written atomically


def test_paths_key_depends_on_sampling_not_on_scoring():
    b = {"name": "sim", "layout": "paper_sim"}
    base = ls.LandscapeConfig()
    assert ls.paths_key(b, base) == ls.paths_key(b, ls.LandscapeConfig(rise_tol=0.01))
    assert ls.paths_key(b, base) != ls.paths_key(b, ls.LandscapeConfig(n_pairs=7))
    assert ls.paths_key(b, base) != ls.paths_key({**b, "layout": "dual_arm"}, base)


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="n_pairs must be >= 1"):
        ls.LandscapeConfig(n_pairs=0).validate()
    with pytest.raises(ValueError, match="rise_tol must be in"):
        ls.LandscapeConfig(rise_tol=1.5).validate()


def test_sim_paths_reproduce_deform_targets_and_step_limits(tmp_path):
    from rodexp import metrics
    from rodexp.plugins.tasks.deform import make_target

    backend = registry.create("backend", "sim")  # paper_sim, q = 2
    try:
        cfg = ls.LandscapeConfig(n_pairs=3, seed=2021)
        paths = ls.make_paths(backend, cfg)
        L = backend.rod_length_m
        limits = ls.step_limits(backend, cfg.max_linear_step_m, cfg.max_angular_step_rad)
        for i in range(3):
            # the same target pose as deform's target i for task.target_seed = 2021
            obs0 = backend.reset()
            t = make_target(backend, np.random.default_rng([2021, i]), obs0,
                            cfg.min_change_rel * L)
            np.testing.assert_allclose(paths.r_star[i], t.r_star, atol=1e-12)
            C = paths.C[i]
            # starts at the start shape, ends on the target shape (the motion that made it)
            np.testing.assert_allclose(C[0], obs0.centerline, atol=1e-9)
            assert metrics.rms_point_error(C[-1], t.c_star) < 1e-6
            # consecutive poses at most one servo step apart, and at least min_points
            K = len(C) - 1
            assert K + 1 >= cfg.min_points
            step = np.abs(paths.r_star[i] - paths.r0[i]) / K
            assert np.all(step <= limits + 1e-12)
    finally:
        backend.close()
    # identity features see exactly the shape-space landscape: every direction alike
    # (visibility 1), and their Gauss-Newton step is the projection of c* - c onto the
    # shape's tangent plane, which never points away from c*
    ident = _Linear(np.eye(2 * backend.n_points))
    m = ls.landscape_metrics(ident, paths, per_pair=True)
    assert m["monotone"] == m["monotone_c"]
    assert m["rank_corr"] == pytest.approx(1.0)
    assert m["visibility"] == pytest.approx(1.0, abs=1e-6)
    assert all(p["gn_cos"] >= 0 for p in m["pairs"])
    assert m["steerable"] == m["monotone_c"]
    # one feature for two DOFs (p < q): some motion changes the shape, not the feature
    one = _Linear(np.ones((1, 2 * backend.n_points)))
    m1 = ls.landscape_metrics(one, paths)
    assert m1["visibility"] < 1e-6 and m1["steerable"] == 0.0
    # a file round trip keeps the Jacobians
    back = ls.load_paths(ls.save_paths(tmp_path / "p.npz", paths))
    assert len(back.G) == 3 and back.G[0].shape == (len(paths.C[0]), 2 * backend.n_points, 2)
    np.testing.assert_array_equal(back.G[1], paths.G[1])
    assert ls.landscape_metrics(ident, back)["steerable"] == m["steerable"]
