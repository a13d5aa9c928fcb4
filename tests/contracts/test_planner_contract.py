"""Contract suite run over every registered planner: fit(library) -> self,
plan(s*, c*, r, s, c) -> waypoints (K, q), the last one the planner's estimate of the pose
that makes c*. The library here is a toy rod whose shape is an affine function of the pose
(two "grippers" at the ends of a 20-point line), recorded along a random walk."""

import numpy as np
import pytest
from toys import toy_library, toy_shape

from rodexp import registry

PLANNERS = registry.available("planner")


@pytest.fixture(params=PLANNERS)
def planner(request):
    return registry.create("planner", request.param).fit(toy_library())


def test_fit_returns_self():
    for name in PLANNERS:
        p = registry.create("planner", name)
        assert p.fit(toy_library()) is p


def test_plan_shape_and_finite(planner):
    lib = toy_library()
    r_star = lib.R[300] + np.array([0.004, -0.003, 0.002, 0.004])  # where the data are
    c_star = toy_shape(r_star)
    s_star = c_star.reshape(-1)[[0, 1, -2, -1]]
    r0 = lib.r_start
    c0 = toy_shape(r0)
    W = np.asarray(planner.plan(s_star, c_star, r0, c0.reshape(-1)[[0, 1, -2, -1]], c0))
    assert W.ndim == 2 and W.shape[1] == 4
    assert np.all(np.isfinite(W))
    if W.shape[0]:
        # inside the per-DOF range of the recorded (feasible) poses
        assert np.all(W[-1] >= lib.R.min(0) - 1e-12) and np.all(W[-1] <= lib.R.max(0) + 1e-12)
        # the estimate is closer to the target pose than the start is
        assert np.max(np.abs(W[-1] - r_star)) < np.max(np.abs(r0 - r_star))


def test_none_plans_nothing():
    p = registry.create("planner", "none").fit(None)
    assert p.plan(np.zeros(2), np.zeros((20, 2)), np.zeros(4), np.zeros(2),
                  np.zeros((20, 2))).shape == (0, 4)


@pytest.mark.parametrize("name", [n for n in PLANNERS if n != "none"])
def test_plan_before_fit_fails_clearly(name):
    p = registry.create("planner", name)
    with pytest.raises(RuntimeError, match="fit"):
        p.plan(np.zeros(2), np.zeros((20, 2)), np.zeros(4), np.zeros(2), np.zeros((20, 2)))


@pytest.mark.parametrize("name", [n for n in PLANNERS if n != "none"])
def test_tiny_library_is_refused(name):
    lib = toy_library(n=1)
    with pytest.raises(ValueError, match="library"):
        registry.create("planner", name).fit(lib)
