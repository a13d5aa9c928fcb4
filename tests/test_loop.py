"""The servo loop against a linear toy backend: saturation, J0, convergence, metrics."""

from dataclasses import dataclass

import numpy as np
import pytest

from rodexp import loop, metrics, registry
from rodexp.interfaces import Observation, ObservationError


class LinearRod:
    """A toy backend: the centerline is an affine function of r (no physics)."""

    def __init__(self, q=2, n_points=20, seed=0):
        rng = np.random.default_rng(seed)
        self.q = q
        self.dof_is_angular = np.zeros(q, bool)
        self.rod_length_m = 1.0
        self.B = rng.normal(size=(2 * n_points, q))
        self.c0 = rng.normal(size=2 * n_points)
        self.r = np.zeros(q)

    def _obs(self):
        return Observation(r=self.r.copy(), centerline=(self.c0 + self.B @ self.r).reshape(-1, 2))

    def reset(self, seed=None):
        self.r = np.zeros(self.q)
        return self._obs()

    def apply(self, u):
        self.r = self.r + u
        return self._obs()

    def close(self):
        pass


class Identity:
    def encode(self, C):
        return np.asarray(C).reshape(np.asarray(C).shape[0], -1)


@dataclass
class Proj:
    W: np.ndarray

    def encode(self, C):
        C = np.asarray(C).reshape(np.asarray(C).shape[0], -1)
        return C @ self.W.T


def test_saturate_scale_keeps_direction_and_limits():
    u, sat = loop.saturate(np.array([0.03, -0.01, 0.5]), np.array([0, 0, 1], bool), 0.01, 0.1)
    assert sat
    assert np.all(np.abs(u[:2]) <= 0.01 + 1e-15) and abs(u[2]) <= 0.1 + 1e-15
    raw = np.array([0.03, -0.01, 0.5])
    np.testing.assert_allclose(u / np.linalg.norm(u), raw / np.linalg.norm(raw))


def test_saturate_clip_and_passthrough():
    u, sat = loop.saturate(np.array([0.03, 0.001]), np.zeros(2, bool), 0.01, 0.1, "clip")
    np.testing.assert_allclose(u, [0.01, 0.001])
    u, sat = loop.saturate(np.array([0.001, 0.002]), np.zeros(2, bool), 0.01, 0.1)
    assert not sat and np.allclose(u, [0.001, 0.002])


def test_saturate_rejects_nan():
    with pytest.raises(ValueError, match="non-finite"):
        loop.saturate(np.array([np.nan, 0.0]), np.zeros(2, bool), 0.01, 0.1)


def test_explore_init_recovers_linear_jacobian_exactly():
    rod = LinearRod(q=2)
    W = np.random.default_rng(3).normal(size=(4, 40))
    feats = Proj(W)
    obs = rod.reset()
    J0, obs = loop.initial_jacobian(rod, feats, loop.JacobianInit(), 4, obs)
    np.testing.assert_allclose(J0, W @ rod.B, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(obs.r, 0.0, atol=1e-15)  # returned to the start


def test_servo_converges_on_linear_rod_and_t2_is_a_priori():
    rod = LinearRod(q=2)
    W = np.random.default_rng(4).normal(size=(4, 40))
    feats = Proj(W)
    est = registry.create("estimator", "r1")
    ctrl = registry.create("controller", "mpc")
    r_star = np.array([0.05, -0.04])
    c_star = (rod.c0 + rod.B @ r_star).reshape(-1, 2)
    obs = rod.reset()
    J0, obs = loop.initial_jacobian(rod, feats, loop.JacobianInit(), 4, obs)
    cfg = loop.ServoConfig(tol=1e-6, max_steps=200)
    rows = []
    res = loop.servo(rod, feats, est, ctrl, c_star, cfg, obs, J0,
                     on_step=lambda k, r: rows.append(k))
    assert res.converged and res.steps < 40
    assert rows == list(range(1, res.steps + 1))
    assert metrics.rms_point_error(res.centerlines[-1], c_star) <= 1e-6
    # exact J0 on a linear map: a-priori prediction error T2 ~ 0 and T1 ~ 0
    assert max(res.history["T2"]) < 1e-9 and max(res.history["T1"]) < 1e-9
    assert max(res.history["u_norm"]) <= np.sqrt(2) * 0.01 + 1e-12


def test_centerline_checks():
    with pytest.raises(ObservationError, match="NaN"):
        loop.centerline_of(Observation(r=np.zeros(2), centerline=np.full((5, 2), np.nan)))
    with pytest.raises(ObservationError, match=r"shape \(N, 2\)"):
        loop.centerline_of(Observation(r=np.zeros(2), centerline=np.zeros((5, 3))))
    with pytest.raises(ObservationError, match="neither"):
        loop.centerline_of(Observation(r=np.zeros(2)))


def test_metrics_definitions():
    c = np.zeros((4, 2))
    cs = np.ones((4, 2))
    assert metrics.t3(c, cs) == pytest.approx(np.sqrt(8))
    assert metrics.rms_point_error(c, cs) == pytest.approx(np.sqrt(2))
    assert metrics.converged(c, cs, np.sqrt(2)) and not metrics.converged(c, cs, 1.4)
    J = np.eye(2)
    assert metrics.t2(np.array([1.0, 0.0]), J, np.array([1.0, 0.0])) == 0.0
