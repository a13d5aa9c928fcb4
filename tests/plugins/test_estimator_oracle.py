"""The oracle estimator: finite differences through the simulator predict small moves."""

import numpy as np
import pytest

from rodexp import loop, registry
from rodexp.data import random_motion_centerlines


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


def test_oracle_at_the_stretch_limit_takes_the_one_sided_difference(sim_and_pca):
    """Found in the dual-arm sweep: the QP keeps the end distance up to the limit exactly,
    and the oracle's probe r + h beyond it made the whole run fail (InfeasibleCommandError)."""
    b, f = sim_and_pca
    b.reset()
    r0 = np.asarray(b.r, dtype=float)
    limit = b.cfg.max_end_distance_ratio * b.rod_length_m
    # slide the grasped x until the ends are exactly at the limit distance
    lo, hi = r0[0], r0[0] + b.rod_length_m
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        r = r0.copy()
        r[0] = mid
        lo, hi = (mid, hi) if b.end_distance_m(b.ends_from_r(r)) <= limit else (lo, mid)
    r_lim = r0.copy()
    r_lim[0] = lo
    b.move_to(r_lim)
    from rodexp.interfaces import InfeasibleCommandError

    with pytest.raises(InfeasibleCommandError):  # the forward probe is out of reach
        b.equilibrium(b.ends_from_r(b.r + np.array([1e-4, 0.0])))
    est = registry.create("estimator", "oracle", h_m=1e-4)
    est.bind(b, f)
    est.reset(np.zeros((4, 2)))
    J = est.J
    assert np.all(np.isfinite(J))
    s0 = loop.encode(f, b.equilibrium(b.ends_from_r(b.r)))
    s_back = loop.encode(f, b.equilibrium(b.ends_from_r(b.r - np.array([1e-4, 0.0]))))
    # column 0 is the backward difference; the other column stays central
    assert np.allclose(J[:, 0], (s0 - s_back) / 1e-4, rtol=1e-9, atol=1e-12)
