"""The servo loop against a linear toy backend: saturation, J0, convergence, metrics."""

from dataclasses import dataclass

import numpy as np
import pytest

from rodexp import limits, loop, metrics, registry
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


class GlitchyRod(LinearRod):
    """Returns NaN centerlines on chosen apply() calls (a lost rod / broken frame)."""

    def __init__(self, bad_calls, **kw):
        super().__init__(**kw)
        self.bad_calls = set(bad_calls)
        self.calls = 0
        self.commands = []

    def apply(self, u):
        self.calls += 1
        self.commands.append(np.array(u))
        obs = super().apply(u)
        if self.calls in self.bad_calls:
            obs.centerline = np.full_like(obs.centerline, np.nan)
        return obs


def _servo_glitchy(bad_calls, **cfg_kw):
    rod = GlitchyRod(bad_calls, q=2)
    feats = Proj(np.random.default_rng(4).normal(size=(4, 40)))
    r_star = np.array([0.05, -0.04])
    c_star = (rod.c0 + rod.B @ r_star).reshape(-1, 2)
    obs = rod.reset()
    J0 = feats.W @ rod.B
    cfg = loop.ServoConfig(tol=1e-6, max_steps=200, **cfg_kw)
    res = loop.servo(rod, feats, registry.create("estimator", "r1"),
                     registry.create("controller", "mpc"), c_star, cfg, obs, J0)
    return rod, res


def test_bad_frames_hold_position_then_recover():
    rod, res = _servo_glitchy({3, 4, 5})
    assert res.converged and res.n_bad_frames == 3
    # after the first bad frame (call 3) the loop commands no motion until a good frame
    assert np.all(rod.commands[3] == 0) and np.all(rod.commands[4] == 0)
    # the accumulated motion is used for the next update: J stays exact on a linear map
    assert max(res.history["T2"]) < 1e-9


def test_bad_frames_abort_policy_and_limit():
    _, res = _servo_glitchy({2}, on_bad_observation="abort")
    assert not res.converged and res.reason == "bad_observation" and res.steps == 2
    _, res = _servo_glitchy(set(range(3, 40)), max_bad_frames=4)
    assert res.reason == "bad_observation" and res.n_bad_frames == 5


def test_skip_policy_keeps_moving():
    rod, res = _servo_glitchy({3}, on_bad_observation="skip")
    assert res.converged and res.n_bad_frames == 1
    assert np.linalg.norm(rod.commands[3]) > 0


class Wrong:
    """An estimator that returns a wildly wrong J after each update (to test resets)."""

    def __init__(self):
        self.J_ = None
        self.resets = 0

    def reset(self, J0):
        self.J_ = np.array(J0, float)
        self.resets += 1

    def update(self, u, y):
        self.J_ = -50.0 * self.J_
        return self.J_

    @property
    def J(self):
        return self.J_


def test_diverging_estimator_is_reset_then_target_aborted():
    rod = LinearRod(q=2)
    feats = Proj(np.random.default_rng(4).normal(size=(4, 40)))
    c_star = (rod.c0 + rod.B @ np.array([0.05, -0.04])).reshape(-1, 2)
    est = Wrong()
    cfg = loop.ServoConfig(tol=1e-9, max_steps=300, divergence_patience=2,
                           max_estimator_resets=3)
    res = loop.servo(rod, feats, est, registry.create("controller", "mpc"), c_star, cfg,
                     rod.reset(), feats.W @ rod.B)
    assert res.reason == "diverged" and res.n_estimator_resets == 4
    assert est.resets == 1 + 3  # the initial reset plus three divergence resets


class GoTo:
    """A planner that plans a straight line to a fixed pose (the loop's side of planning)."""

    def __init__(self, r):
        self.r = np.asarray(r, float)

    def plan(self, s_star, c_star, r, s, c):
        return self.r[None, :]


def test_servo_with_a_plan_follows_explores_then_servoes():
    rod = LinearRod(q=2)
    feats = Proj(np.random.default_rng(4).normal(size=(4, 40)))
    r_star = np.array([0.2, -0.15])
    c_star = (rod.c0 + rod.B @ r_star).reshape(-1, 2)
    cfg = loop.ServoConfig(tol=1e-6, max_steps=200)
    res = loop.servo(rod, feats, registry.create("estimator", "r1"),
                     registry.create("controller", "mpc"), c_star, cfg, rod.reset(), None,
                     planner=GoTo(r_star + np.array([0.004, 0.003])))
    assert res.converged
    assert res.steps_plan == 21  # 0.204 m at 1 cm per step in a straight line: 20.4 steps
    assert res.steps_explore == 4  # +/- along each of q = 2 DOFs
    assert res.steps > res.steps_plan + res.steps_explore  # the local servo finished
    phase = np.array(res.history["phase"])
    assert list(phase[:21]) == [loop.PHASE_PLAN] * 21
    assert list(phase[21:25]) == [loop.PHASE_EXPLORE] * 4
    assert set(phase[25:]) == {loop.PHASE_SERVO}
    # the exploration at the arrival gives the exact J of the linear rod: T2 ~ 0
    assert np.nanmax(res.history["T2"]) < 1e-9
    np.testing.assert_allclose(res.J, feats.W @ rod.B, rtol=1e-6)


def test_plan_steps_count_against_the_budget():
    rod = LinearRod(q=2)
    feats = Proj(np.random.default_rng(4).normal(size=(4, 40)))
    c_star = (rod.c0 + rod.B @ np.array([0.5, 0.0])).reshape(-1, 2)
    cfg = loop.ServoConfig(tol=1e-9, max_steps=30)
    res = loop.servo(rod, feats, registry.create("estimator", "r1"),
                     registry.create("controller", "mpc"), c_star, cfg, rod.reset(), None,
                     planner=GoTo([1.0, 0.0]))
    assert not res.converged and res.steps == 30 and res.steps_plan == 30


def test_servo_without_planner_needs_J0():
    rod = LinearRod(q=2)
    with pytest.raises(ValueError, match="J0"):
        loop.servo(rod, Identity(), registry.create("estimator", "r1"),
                   registry.create("controller", "mpc"), rod._obs().centerline + 1,
                   loop.ServoConfig(), rod.reset(), None)


def test_a_bad_frame_while_exploring_after_a_plan_keeps_J0_exact():
    rod = GlitchyRod({23}, q=2)  # call 23: the second exploratory move (21 plan steps first)
    feats = Proj(np.random.default_rng(4).normal(size=(4, 40)))
    r_star = np.array([0.2, -0.15])
    c_star = (rod.c0 + rod.B @ r_star).reshape(-1, 2)
    res = loop.servo(rod, feats, registry.create("estimator", "r1"),
                     registry.create("controller", "mpc"), c_star,
                     loop.ServoConfig(tol=1e-6, max_steps=200), rod.reset(), None,
                     planner=GoTo(r_star + np.array([0.004, 0.003])))
    assert res.converged and res.n_bad_frames == 1 and res.steps_plan == 21
    np.testing.assert_allclose(res.J, feats.W @ rod.B, rtol=1e-6)


class Blind:
    """Features that see only the first coordinate of the centerline: the servo on them
    stalls with the shape still off (a feature-resolution limit)."""

    def encode(self, C):
        C = np.asarray(C).reshape(np.asarray(C).shape[0], -1)
        return C[:, :1] * 1.0


def test_refine_on_the_centerline_finishes_what_blind_features_cannot():
    rod = LinearRod(q=2)
    feats = Blind()
    c_star = (rod.c0 + rod.B @ np.array([0.05, -0.04])).reshape(-1, 2)
    obs = rod.reset()
    J0, obs = loop.initial_jacobian(rod, feats, loop.JacobianInit(), 1, obs)
    est, ctrl = registry.create("estimator", "r1"), registry.create("controller", "mpc")
    plain = loop.servo(rod, feats, est, ctrl, c_star, loop.ServoConfig(tol=1e-6), obs, J0)
    assert not plain.converged and not plain.refined
    obs = rod.reset()
    J0, obs = loop.initial_jacobian(rod, feats, loop.JacobianInit(), 1, obs)
    res = loop.servo(rod, feats, est, ctrl, c_star,
                     loop.ServoConfig(tol=1e-6, refine="centerline"), obs, J0)
    assert res.converged and res.refined and res.steps_explore == 4
    assert res.steps < 100


def test_a_target_aborted_for_bad_frames_trips_the_robots_watchdog():
    class Watched(GlitchyRod):
        lost = None

        def report_lost(self, reason):
            self.lost = reason

    rod = Watched(set(range(3, 60)), q=2)
    feats = Proj(np.random.default_rng(4).normal(size=(4, 40)))
    c_star = (rod.c0 + rod.B @ np.array([0.05, -0.04])).reshape(-1, 2)
    res = loop.servo(rod, feats, registry.create("estimator", "r1"),
                     registry.create("controller", "mpc"), c_star,
                     loop.ServoConfig(tol=1e-6, max_bad_frames=4), rod.reset(),
                     feats.W @ rod.B)
    assert res.reason == "bad_observation" and "5 bad frame(s)" in rod.lost
    assert all(np.all(u == 0) for u in rod.commands[3:])  # held still meanwhile


def _image_obs(ref=(3.0, 4.0)):
    return Observation(r=np.zeros(2), image=np.zeros((8, 8, 3), np.uint8),
                       info={"reference_px": np.array(ref)})


LINE = np.column_stack([np.arange(5.0), np.zeros(5)])


def test_centerline_of_passes_reference_px_only_to_an_extractor_that_takes_it():
    seen = {}

    class WithRef:
        def extract(self, image, reference_px=None):
            seen["ref"] = reference_px
            return LINE

    class WithKwargs:
        def extract(self, image, **options):
            seen["kw"] = options
            return LINE

    class ImageOnly:
        def extract(self, image):
            seen["only"] = True
            return LINE

    for ex in (WithRef(), WithKwargs(), ImageOnly()):
        np.testing.assert_array_equal(loop.centerline_of(_image_obs(), ex), LINE)
    np.testing.assert_array_equal(seen["ref"], [3.0, 4.0])
    np.testing.assert_array_equal(seen["kw"]["reference_px"], [3.0, 4.0])
    assert seen["only"] is True
    assert loop.takes_reference_px(WithRef()) and loop.takes_reference_px(WithKwargs())
    assert not loop.takes_reference_px(ImageOnly())


def test_a_type_error_inside_an_extractor_propagates():
    """A TypeError raised by the extractor's own code is a bug to see, not a sign that the
    optional argument is missing: it must not be swallowed (nor the call repeated)."""
    calls = []

    class Broken:
        def extract(self, image, reference_px=None):
            calls.append(reference_px)
            return np.zeros(5) + "text"  # TypeError inside the extractor

    class BrokenImageOnly:
        def extract(self, image):
            calls.append(None)
            raise TypeError("inner bug")

    with pytest.raises(TypeError):
        loop.centerline_of(_image_obs(), Broken())
    assert len(calls) == 1
    with pytest.raises(TypeError, match="inner bug"):
        loop.centerline_of(_image_obs(), BrokenImageOnly())
    assert len(calls) == 2


@pytest.mark.parametrize("q", [3, 12])  # the plain-float path and the NumPy path
def test_saturate_to_per_dof_limits_with_slack(q):
    lim = np.linspace(0.01, 0.1, q)
    u = 2.0 * lim * np.where(np.arange(q) % 2, -1.0, 1.0)
    u[0] = 3.0 * lim[0]
    v, sat = limits.saturate_to(u, lim)
    assert sat
    np.testing.assert_allclose(v, u / 3.0, rtol=1e-15)
    v, sat = limits.saturate_to(u, lim, "clip")
    np.testing.assert_allclose(np.abs(v), lim, rtol=1e-15)
    at = lim * (1 + 1e-13)  # over the limit by a hair: passes only with the slack
    assert limits.saturate_to(at, lim)[1]
    v, sat = limits.saturate_to(at, lim, slack=1e-12)
    assert not sat and np.array_equal(v, at)
    with pytest.raises(ValueError, match="saturation mode 'fast' not in"):
        limits.saturate_to(u, lim, "fast")
    with pytest.raises(ValueError, match="non-finite"):
        limits.saturate_to(np.full(q, np.inf), lim)


def test_saturate_is_saturate_to_bit_for_bit():
    rng = np.random.default_rng(5)
    is_ang = np.array([0, 0, 1, 0, 0, 1], bool)
    lim = np.where(is_ang, 0.1, 0.01)
    for _ in range(200):
        u = rng.normal(scale=0.02, size=6) * np.where(is_ang, 10.0, 1.0)
        for mode in ("scale", "clip"):
            a, sa = loop.saturate(u, is_ang, 0.01, 0.1, mode)
            b, sb = limits.saturate_to(u, lim, mode)
            c, sc = loop.saturate(u, is_ang, np.float64(0.01), np.float64(0.1), mode)
            assert sa == sb == sc and np.array_equal(a, b) and np.array_equal(a, c)


def test_clamp_on_segment_finds_the_edge_of_a_convex_set():
    inside = lambda r: float(np.hypot(*r)) <= 1.0  # noqa: E731 - the unit disk
    low, high = np.array([-2.0, -2.0]), np.array([2.0, 0.5])
    # feasible after the box clip: returned as clipped
    np.testing.assert_array_equal(
        limits.clamp_on_segment(np.zeros(2), np.array([0.3, 0.9]), low, high, inside),
        [0.3, 0.5])
    # outside the disk: the point of the segment on its edge, to 2^-50
    r = limits.clamp_on_segment(np.zeros(2), np.array([3.0, 0.0]), low, high, inside)
    assert inside(r) and abs(r[0] - 1.0) < 1e-14 and r[1] == 0.0
