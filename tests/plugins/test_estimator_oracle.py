"""The oracle estimator: finite differences through the simulator predict small moves."""

import numpy as np
import pytest

from rodexp import loop, registry
from rodexp.plugins.tasks.common import random_motion_centerlines


@pytest.fixture(scope="module")
def sim_and_pca():
    b = registry.create("backend", "sim")
    C, _ = random_motion_centerlines(b, 400, np.random.default_rng(0), 0.01, 0.1)
    f = registry.create("features", "pca", p=4).fit(C.reshape(len(C), -1))
    b.reset()
    return b, f


def test_oracle_predicts_a_small_move(sim_and_pca):
    b, f = sim_and_pca
    obs = b.reset()
    est = registry.create("estimator", "oracle")
    est.bind(b, f)
    est.reset(np.zeros((4, 2)))
    J = est.J
    s0 = loop.encode(f, obs.centerline)
    u = np.array([0.002, -0.001])
    s1 = loop.encode(f, b.apply(u).centerline)
    y = s1 - s0
    assert np.linalg.norm(y - J @ u) < 0.02 * np.linalg.norm(y)
    J1 = est.update(u, y)  # re-evaluated at the new pose
    assert not np.allclose(J1, J) and np.all(np.isfinite(J1))


def test_oracle_without_simulator_is_a_clear_error():
    est = registry.create("estimator", "oracle")
    with pytest.raises(TypeError, match="needs the simulator"):
        est.bind(object(), None)
    est.reset(np.zeros((4, 2)))
    with pytest.raises(RuntimeError, match="not bound"):
        est.update(np.ones(2), np.ones(4))
