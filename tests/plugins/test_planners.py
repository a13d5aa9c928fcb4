"""Planner-specific behaviour: the inverse models, the roadmap's graph and its paths."""

import numpy as np
import pytest
from toys import toy_library, toy_shape

from rodexp import registry
from rodexp.interfaces import ShapeLibrary
from rodexp.plugins.planners.inverse import RidgeInverse, nearest_index
from rodexp.plugins.planners.planners import _pull_string


def test_ridge_recovers_an_affine_map():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(300, 12))
    W = rng.normal(size=(12, 3))
    R = X @ W + np.array([0.5, -1.0, 2.0])
    model = RidgeInverse(alphas=[1e-10, 1e-3, 1.0]).fit(X, R, np.ones(3))
    assert model.alpha_ == 1e-10
    x = rng.normal(size=12)
    np.testing.assert_allclose(model.predict(x), x @ W + [0.5, -1.0, 2.0], atol=1e-7)


def test_ridge_knn_correction_removes_a_nonlinearity():
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, size=(4000, 2))
    R = np.c_[X[:, 0], np.sin(3 * X[:, 1])]
    x = np.array([0.3, 0.5])
    plain = RidgeInverse().fit(X, R, np.ones(2)).predict(x)
    knn = RidgeInverse(knn=8).fit(X, R, np.ones(2)).predict(x)
    truth = np.array([0.3, np.sin(1.5)])
    assert np.abs(knn - truth).max() < 0.05 < np.abs(plain - truth).max()


def test_nearest_index_orders_by_distance():
    X = np.array([[0.0, 0], [1, 0], [0.2, 0], [5, 5]])
    np.testing.assert_array_equal(nearest_index(X, np.array([0.1, 0.0]), 3), [0, 2, 1])


def test_inverse_planner_on_the_toy_rod_is_exact():
    """The toy rod's pose is linear in its shape: the inverse estimate is exact."""
    lib = toy_library()
    p = registry.create("planner", "inverse").fit(lib)
    r_star = np.array([0.05, 0.02, 0.65, -0.03])
    W = p.plan(None, toy_shape(r_star), lib.r_start, None, toy_shape(lib.r_start))
    np.testing.assert_allclose(W[-1], r_star, atol=1e-6)


def test_nearest_planner_returns_a_library_pose():
    lib = toy_library()
    p = registry.create("planner", "nearest").fit(lib)
    i = 123
    W = p.plan(lib.S[i], lib.C[i], lib.r_start, lib.S[0], lib.C[0])
    np.testing.assert_array_equal(W, lib.R[i][None, :])


def test_pull_string_keeps_corners_and_drops_collinear_nodes():
    Z = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [3, 1], [3, 2], [3, 3.0]])
    assert _pull_string(Z, 0.1) == [0, 3, 6]
    assert _pull_string(Z, 10.0) == [0, 6]


def fold_library():
    """A library over a 2-D pose square whose shape jumps across the wall x = 0.5, y < 0.7
    (a snap-through: the shape offset is the angle around the wall's tip, continuous
    everywhere but across the wall) and is continuous around it: a path from the lower left
    to the lower right must go around the wall's top."""
    xs = np.linspace(0.0, 1.0, 41)
    R, C = [], []
    for i, y in enumerate(np.linspace(0.0, 1.0, 41)):
        row = xs if i % 2 == 0 else xs[::-1]  # a boustrophedon recording, one segment
        for x in row:
            R.append([x, y])
            jump = np.arctan2(x - 0.5, y - 0.7) / np.pi  # jumps by 2 across the wall
            t = np.linspace(0, 1, 10)
            C.append(np.c_[t, x * t + y * (1 - t) + jump])
    R, C = np.array(R), np.array(C)
    seg = np.arange(len(R)) // 41  # rows are separate segments (the jump is not recorded)
    return ShapeLibrary(C=C, R=R, S=C.reshape(len(C), -1)[:, 1::2], segment=seg,
                        r_start=R[0], dof_scale=np.full(2, 0.025))


def test_roadmap_goes_around_a_shape_jump():
    lib = fold_library()
    p = registry.create("planner", "roadmap", radius_steps=3.0, neighbours=12,
                        max_detour=5.0, goal_candidates=5, estimate="nearest").fit(lib)
    start, goal = np.array([0.2, 0.1]), np.array([0.8, 0.1])
    i_goal = int(np.argmin(np.linalg.norm(lib.R - goal, axis=1)))
    i_start = int(np.argmin(np.linalg.norm(lib.R - start, axis=1)))
    W = p.plan(lib.S[i_goal], lib.C[i_goal], lib.R[i_start], lib.S[i_start], lib.C[i_start])
    assert len(W) >= 3
    # the route crosses x = 0.5 above the wall (within the string-pulling tube), where the
    # straight line would have crossed it at y = 0.1
    path = np.vstack([lib.R[i_start], W])
    for a, b in zip(path[:-1], path[1:], strict=True):
        if (a[0] - 0.5) * (b[0] - 0.5) < 0:
            y = a[1] + (0.5 - a[0]) / (b[0] - a[0]) * (b[1] - a[1])
            assert y >= 0.7 - 3 * 0.025, path
    np.testing.assert_allclose(W[-1], lib.R[i_goal], atol=1e-12)


@pytest.mark.parametrize("bad", [{"input": "pixels"}, {"alphas": []}, {"knn": -1}])
def test_inverse_config_is_checked(bad):
    from rodexp.registry import PluginConfigError

    with pytest.raises((ValueError, PluginConfigError)):
        registry.create("planner", "inverse", **bad)
