"""Every safety rule of the ur5 backend trips, against the simulated cell (no hardware).

The simulated cell puts SimulatedArm objects (same methods as the ur_rtde wrapper) behind the
backend, so these tests check what an arm would have received: speedL calls, speedStop calls.
"""

import os
import signal

import numpy as np
import pytest

from rodexp.interfaces import InfeasibleCommandError
from rodexp.plugins.backends.ur5 import (
    NonFiniteCommandError,
    PoseOutOfBoundsError,
    RodLostError,
    SafetyError,
    StaleFrameError,
    TerminatedError,
    UR5Backend,
)

START = np.array([0.0, 0.0, 0.5, 0.6, 0.0, -0.5])


@pytest.fixture
def make():
    made = []

    def _make(**params):
        b = UR5Backend(**params)
        b.reset(seed=0)
        made.append(b)
        return b

    yield _make
    for b in made:
        b.close()


def n_calls(b, name):
    return [sum(1 for c in arm.calls if c[0] == name) for arm in b.sim_arms]


def last_call(b):
    return [arm.calls[-1][0] for arm in b.sim_arms]


def assert_stopped(b):
    """Both arms got a speedStop after their last speedL and are not moving."""
    for arm in b.sim_arms:
        names = [c[0] for c in arm.calls]
        assert "speedStop" in names
        if "speedL" in names:
            assert max(i for i, n in enumerate(names) if n == "speedStop") > max(
                i for i, n in enumerate(names) if n == "speedL")
        assert not arm.is_moving


def test_apply_moves_by_u_and_reports_measured_motion(make):
    b = make()
    u = np.array([0.002, -0.001, 0.01, -0.002, 0.001, -0.02])
    obs = b.apply(u)
    np.testing.assert_allclose(obs.r, START + u, atol=1e-12)
    np.testing.assert_allclose(obs.info["u_applied"], u, atol=1e-12)
    assert obs.centerline is None and obs.image.shape == (480, 640, 3)
    assert obs.info["centerline_px_true"].shape == (100, 2)
    # one speedL per arm for one period, then a speedStop (stop_each_step)
    assert n_calls(b, "speedL") == [1, 1] and last_call(b) == ["speedStop", "speedStop"]
    xd, a, t = b.sim_arms[0].calls[-2][1]
    assert t == pytest.approx(0.5) and a == pytest.approx(0.25)
    np.testing.assert_allclose(xd, [0.004, -0.002, 0, 0, 0, 0.02], atol=1e-12)
    # arm 1's base is turned by pi: its x, y speeds are mirrored, the angular speed is not
    xd1 = b.sim_arms[1].calls[-2][1][0]
    np.testing.assert_allclose(xd1, [0.004, -0.002, 0, 0, 0, -0.04], atol=1e-12)


def test_velocity_saturation_clips_each_dof(make):
    b = make()
    u = np.array([0.05, 0.001, 0.5, 0.0, -0.05, 0.0])
    obs = b.apply(u)
    step = np.array([0.005, 0.005, 0.05, 0.005, 0.005, 0.05])  # 0.01 m/s, 0.1 rad/s x 0.5 s
    np.testing.assert_allclose(obs.info["u_sent"], np.clip(u, -step, step), atol=1e-15)
    np.testing.assert_allclose(obs.info["u_applied"], obs.info["u_sent"], atol=1e-12)
    assert obs.info["saturated"] and obs.info["clamped"]
    for arm in b.sim_arms:
        for name, args, _ in arm.calls:
            if name == "speedL":
                assert np.all(np.abs(args[0][:2]) <= 0.01 + 1e-12)
                assert abs(args[0][5]) <= 0.1 + 1e-12


def test_velocity_saturation_scale_keeps_the_direction(make):
    b = make(velocity_saturation="scale")
    u = np.array([0.05, 0.01, 0.0, 0.0, 0.0, 0.0])
    obs = b.apply(u)
    np.testing.assert_allclose(obs.info["u_sent"], u / 10, atol=1e-15)


def test_workspace_box_refuses_and_stops(make):
    b = make()
    b.move_to(np.array([0.278, 0.0, 0.5, 0.6, 0.0, -0.5]))
    n_before = n_calls(b, "speedL")
    with pytest.raises(InfeasibleCommandError, match="x0 .* outside the workspace box"):
        b.apply(np.array([0.004, 0, 0, 0, 0, 0]))  # x0 would be 0.282 > 0.28
    assert n_calls(b, "speedL") == n_before
    assert_stopped(b)


def test_workspace_box_on_move_to_and_angles(make):
    b = make()
    with pytest.raises(InfeasibleCommandError, match="theta1"):
        b.move_to(np.array([0.0, 0.0, 0.5, 0.6, 0.0, 1.0]))
    with pytest.raises(InfeasibleCommandError, match="y0"):
        b.move_to(np.array([0.0, 0.5, 0.5, 0.6, 0.0, -0.5]))
    assert n_calls(b, "speedL") == [0, 0]
    np.testing.assert_allclose(b.r, START, atol=1e-12)


def test_gripper_distance_never_overstretches_the_rod(make):
    b = make()
    limit = 0.95 * 0.8
    far = np.array([-0.1, 0.0, 0.5, 0.7, 0.0, -0.5])  # 0.8 m apart, both inside their boxes
    with pytest.raises(InfeasibleCommandError, match="overstretched"):
        b.move_to(far)
    b.move_to(np.array([-0.1, 0.0, 0.5, limit - 0.1 - 0.002, 0.0, -0.5]))
    n_before = n_calls(b, "speedL")
    with pytest.raises(InfeasibleCommandError, match="overstretched"):
        b.apply(np.array([-0.002, 0, 0, 0.002, 0, 0]))
    assert n_calls(b, "speedL") == n_before
    assert_stopped(b)
    assert b.safety.violation(b.r) is None


def test_on_infeasible_clamp_stays_inside(make):
    b = make(on_infeasible="clamp")
    b.move_to(np.array([0.278, 0.0, 0.5, 0.6, 0.0, -0.5]))
    obs = b.apply(np.array([0.004, 0, 0, 0, 0, 0]))
    assert obs.info["clamped"] and obs.r[0] <= 0.28 + 1e-12


def test_stale_frame_trips_the_watchdog(make):
    b = make()
    b.apply(np.zeros(6))
    b.camera_.freeze()  # the camera stops delivering: every read returns the old frame
    b.apply(np.full(6, 0.001))  # 0.5 s old: still within max_frame_age_s = 0.5
    with pytest.raises(StaleFrameError, match="old"):
        b.apply(np.full(6, 0.001))
    assert_stopped(b)


def test_black_or_missing_frame_means_rod_lost(make):
    b = make()
    b.camera_.blackout()
    with pytest.raises(RodLostError, match="black"):
        b.apply(np.full(6, 0.001))
    assert_stopped(b)
    b.camera_.blackout(False)
    b.camera_.drop()
    with pytest.raises(RodLostError, match="no camera frame"):
        b.apply(np.full(6, 0.001))
    assert_stopped(b)


def test_report_lost_stops_and_latches_until_reset(make):
    b = make()
    b.apply(np.full(6, 0.001))
    stops = n_calls(b, "speedStop")
    b.report_lost("extractor failed")
    assert [n - s for n, s in zip(n_calls(b, "speedStop"), stops, strict=True)] == [1, 1]
    n_before = n_calls(b, "speedL")
    with pytest.raises(RodLostError):
        b.apply(np.full(6, 0.001))
    assert n_calls(b, "speedL") == n_before
    b.apply(np.zeros(6))  # holding still (observing) is allowed
    b.clear_lost()
    b.apply(np.full(6, 0.001))
    b.report_lost()
    b.reset(seed=0)
    b.apply(np.full(6, 0.001))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_command_never_reaches_an_arm(make, bad):
    b = make()
    u = np.zeros(6)
    u[4] = bad
    with pytest.raises(NonFiniteCommandError, match="not finite") as info:
        b.apply(u)
    assert isinstance(info.value, SafetyError) and isinstance(info.value, ValueError)
    assert n_calls(b, "speedL") == [0, 0] and n_calls(b, "speedStop") == [1, 1]
    with pytest.raises(ValueError, match="shape"):
        b.apply(np.zeros(5))
    with pytest.raises(NonFiniteCommandError):
        b.move_to(np.full(6, np.nan))


def _raise_in_period(b, exc):
    """Make the wait of the control period (after speedL was sent) raise ``exc``."""
    def boom(t):
        raise exc
    b.clock.sleep_until = boom


def test_keyboard_interrupt_inside_apply_stops_both_arms(make):
    b = make()
    _raise_in_period(b, KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        b.apply(np.full(6, 0.001))
    assert n_calls(b, "speedL") == [1, 1]  # the motion had started ...
    assert_stopped(b)  # ... and was stopped


def test_keyboard_interrupt_inside_move_to_stops_both_arms(make):
    b = make()
    calls = {"n": 0}
    real = b.clock.sleep_until

    def later(t):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        real(t)

    b.clock.sleep_until = later
    with pytest.raises(KeyboardInterrupt):
        b.move_to(np.array([0.1, 0.0, 0.5, 0.6, 0.0, -0.5]))
    assert n_calls(b, "speedL") == [3, 3]
    assert_stopped(b)


def test_sigterm_inside_apply_stops_both_arms(make):
    b = make()
    before = signal.getsignal(signal.SIGTERM)

    def term(t):
        os.kill(os.getpid(), signal.SIGTERM)

    b.clock.sleep_until = term
    with pytest.raises(TerminatedError):
        b.apply(np.full(6, 0.001))
    assert_stopped(b)
    assert signal.getsignal(signal.SIGTERM) is before  # handlers restored


def test_any_exception_escaping_stops_both_arms(make):
    b = make()
    _raise_in_period(b, RuntimeError("camera driver crashed"))
    with pytest.raises(RuntimeError, match="crashed"):
        b.apply(np.full(6, 0.001))
    assert_stopped(b)

    def broken(*a, **k):
        raise OSError("USB unplugged")

    b2 = make()
    b2.camera_.read = broken
    with pytest.raises(OSError, match="USB"):
        b2.apply(np.full(6, 0.001))
    assert_stopped(b2)


def test_measured_pose_outside_the_box_trips(make):
    b = make()
    arm = b.sim_arms[0]
    arm.speedL([0.0, 2.0, 0.0, 0.0, 0.0, 0.0], 1.0, 1.0)  # something pushes the arm away
    with pytest.raises(PoseOutOfBoundsError, match="measured pose"):
        b.apply(np.zeros(6))
    assert not arm.is_moving


def test_dry_run_never_calls_speedL(make):
    b = make(dry_run=True)
    obs = b.apply(np.full(6, 0.002))
    b.move_to(np.array([0.05, 0.0, 0.5, 0.6, 0.0, -0.5]))
    assert n_calls(b, "speedL") == [0, 0]
    np.testing.assert_allclose(obs.r, START, atol=1e-12)  # nothing moved
    np.testing.assert_allclose(obs.info["u_applied"], 0.0, atol=1e-12)
    assert obs.info["dry_run"] and obs.image is not None
    logged = [e for e in b.dry_run_log if e[1] == "speedL"]
    assert len(logged) == 2 * (1 + 10)  # apply + 10 planned move steps (0.05 m at 5 mm)
    assert all(len(arm.log) > 0 for arm in b.arms_)  # DryRunArm logs
    # the safety rules still apply in a dry run
    with pytest.raises(NonFiniteCommandError):
        b.apply(np.full(6, np.nan))


def test_close_stops_ends_the_script_and_is_idempotent(make):
    b = make()
    b.apply(np.full(6, 0.001))
    arms = b.sim_arms
    b.close()
    b.close()
    for arm in arms:
        names = [c[0] for c in arm.calls]
        assert "stopScript" in names and names.index("speedStop") < len(names)
        assert not arm.is_moving
    with pytest.raises(RuntimeError, match="reset"):
        b.apply(np.zeros(6))


def test_step_constraints_keep_every_rule():
    """Random steps within the step limits that satisfy the linearised rules pass the
    layer's own feasibility check (no clamp, no refusal), near the distance limits too."""
    from rodexp.plugins.backends.ur5.backend import UR5Backend, UR5Config
    from rodexp.plugins.backends.ur5.safety import SafetyLayer

    c = UR5Config()
    lim = UR5Backend(control_period_s=1.0).limits  # the limits as the backend builds them
    layer = SafetyLayer(lim, lambda reason: None)
    rng = np.random.default_rng(0)
    max_step = np.array([0.01, 0.01, 0.1, 0.01, 0.01, 0.1])
    r = np.array(c.start_r, dtype=float)
    n_ok, slack = 0, np.inf
    for k in range(600):
        cons = layer.step_constraints(r, max_step)
        lim = cons.distances[0]
        slack = min(slack, lim.r_max - lim.dist, lim.dist - lim.r_min)
        u = rng.uniform(-max_step, max_step)
        u[[0, 3]] += (-0.01, 0.01) if k < 300 else (0.01, -0.01)  # stretch, then squeeze
        u = np.clip(u, -max_step, max_step)
        A, b = cons.linear()
        if np.any(A @ u > b) or np.any(u < cons.lower) or np.any(u > cons.upper):
            continue
        assert cons.violation(u) == 0.0
        assert layer.violation(r + u) is None
        r = r + u
        n_ok += 1
    assert n_ok > 50 and slack < 0.01  # ... and a distance rule was reached
