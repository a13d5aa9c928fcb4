"""The ``sim`` backend: layouts, the apply/move_to/equilibrium contract, infeasible commands."""

from __future__ import annotations

import numpy as np
import pytest

from rodexp import registry
from rodexp.interfaces import Backend, InfeasibleCommandError, Observation
from rodexp.plugins.backends.sim import SimBackend


@pytest.fixture()
def sim() -> SimBackend:
    b = SimBackend()
    b.reset()
    return b


def test_paper_sim_defaults(sim):
    assert isinstance(sim, Backend)
    assert sim.q == 2 and sim.dof_names == ["x1", "y1"]
    assert sim.dof_is_angular.tolist() == [False, False]
    assert sim.rod_length_m == 0.8 and sim.n_points == 100
    obs = sim.reset()
    assert isinstance(obs, Observation)
    np.testing.assert_allclose(obs.r, [0.4, 0.4])
    c = obs.centerline
    assert c.shape == (100, 2)
    np.testing.assert_allclose(c[0], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(c[-1], [0.4, 0.4], atol=1e-9)
    seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
    np.testing.assert_allclose(seg, 0.8 / 99, rtol=1e-9)  # inextensible, equidistant
    # visibly bent: far from the straight chord
    chord = np.array([0.4, 0.4]) / np.hypot(0.4, 0.4)
    off = np.abs(c[:, 0] * chord[1] - c[:, 1] * chord[0])
    assert off.max() > 0.05
    # deterministic
    np.testing.assert_array_equal(sim.reset(seed=3).centerline, c)


def test_registry_creates_both_layouts():
    b = registry.create("backend", "sim", layout="dual_arm")
    assert b.q == 6
    assert b.dof_names == ["x0", "y0", "theta0", "x1", "y1", "theta1"]
    assert b.dof_is_angular.tolist() == [False, False, True, False, False, True]


def test_config_errors_are_clear():
    with pytest.raises(ValueError, match="observation must be 'centerline' or 'image'"):
        SimBackend(observation="video")
    with pytest.raises(ValueError, match="unknown layout"):
        SimBackend(layout="tri_arm")
    with pytest.raises(ValueError, match="on_infeasible"):
        SimBackend(on_infeasible="ignore")
    with pytest.raises(registry.PluginConfigError, match="length_m"):
        registry.create("backend", "sim", lenght_m=1.0)


def test_bad_commands_raise_value_errors(sim):
    with pytest.raises(ValueError, match=r"u must have shape \(q,\) = \(2,\), got \(3,\)"):
        sim.apply(np.zeros(3))
    with pytest.raises(ValueError, match="u must be finite"):
        sim.apply(np.array([np.nan, 0.0]))
    with pytest.raises(RuntimeError, match="reset"):
        SimBackend().apply(np.zeros(2))


def test_infeasible_command_raises_and_keeps_the_state(sim):
    before = sim.state()
    msg = r"rod ends 0\.92\d* m apart on a 0\.8 m rod \(max allowed 0\.792 m\)"
    with pytest.raises(InfeasibleCommandError, match=msg):
        sim.apply(np.array([0.2, 0.3]))  # gripper at (0.6, 0.7): 0.92 m from the fixed end
    with pytest.raises(InfeasibleCommandError, match="outside the workspace"):
        sim.apply(np.array([-0.5, 0.0]))
    assert sim.state() == before


def test_clamp_mode_clamps_and_reports(sim):
    b = SimBackend(on_infeasible="clamp")
    b.reset()
    obs = b.apply(np.array([0.2, 0.3]))
    assert obs.info["clamped"] is True
    d = np.hypot(*obs.r)
    assert d <= 0.99 * 0.8 + 1e-9 and d > 0.99 * 0.8 - 1e-6  # on the boundary
    np.testing.assert_allclose(obs.info["u_applied"], obs.r - [0.4, 0.4])
    # direction kept (segment towards the target)
    u = obs.info["u_applied"]
    assert abs(u[0] * 0.3 - u[1] * 0.2) < 1e-12
    ok = b.apply(np.array([-0.01, 0.0]))
    assert ok.info["clamped"] is False
    obs = b.apply(np.array([10.0, 0.0]))  # far outside the workspace box
    assert obs.info["clamped"] and obs.r[0] <= b.r_high[0] + 1e-12


def test_apply_substeps_and_info(sim):
    obs = sim.apply(np.array([0.002, -0.003]))
    assert obs.info["substeps"] == 1 and obs.info["clamped"] is False
    assert obs.info["solve_ms"] > 0 and np.isfinite(obs.info["energy_J"])
    np.testing.assert_allclose(obs.r, [0.402, 0.397])
    np.testing.assert_allclose(obs.centerline[-1], obs.r, atol=1e-9)
    obs = sim.apply(np.array([0.035, 0.0]))  # > max_step_m = 0.01: four sub-steps
    assert obs.info["substeps"] == 4


def test_warm_started_path_follows_the_branch(sim):
    """Once round a 5 cm circle about the start in 2 mm steps: the shape changes
    continuously, never snaps, and returns to the start shape."""
    c0 = sim.reset().centerline
    r0 = np.array([0.4, 0.4])
    n = 160
    prev = c0
    pts = r0 + 0.05 * np.stack(
        [np.cos(np.linspace(0, 2 * np.pi, n + 1)) - 1, np.sin(np.linspace(0, 2 * np.pi, n + 1))],
        axis=1,
    )
    max_move = 0.0
    for k in range(1, n + 1):
        obs = sim.apply(pts[k] - pts[k - 1])
        assert not obs.info["snapped"]
        assert obs.info["method"] == "newton"
        max_move = max(max_move, float(np.max(np.linalg.norm(obs.centerline - prev, axis=1))))
        prev = obs.centerline
    step = 2 * np.pi * 0.05 / n
    assert max_move < 3 * step  # continuity: no point jumps more than a few gripper steps
    np.testing.assert_allclose(prev, c0, atol=1e-8)


def test_snap_through_is_downhill_and_stable():
    """Turning one clamp of an arched rod (ends 0.5 m apart on a 0.8 m rod) makes the arch
    snap through to the other side: flagged in info, downhill in energy, stable after."""
    b = SimBackend(layout="custom", end0_dofs=[], end1_dofs=["theta"],
                   end0_start=[0.0, 0.0, 0.0], end1_start=[0.5, 0.0, 0.0],
                   theta_range_rad=4.0)
    obs = b.reset()
    assert obs.centerline[:, 1].mean() > 0.1  # arched upwards
    snaps = []
    prev = obs
    for _ in range(40):
        obs = b.apply(np.array([0.05]))
        assert b.rod_.kkt_inertia_ok(b.sol_.theta, b.sol_.mu, *b.ends_[:, 2])
        if obs.info["snapped"]:
            snaps.append((prev, obs))
        prev = obs
    assert len(snaps) == 1
    before, after = snaps[0]
    assert 0.8 < after.r[0] < 1.4
    assert after.centerline[:, 1].mean() < -0.05  # now on the other side
    assert after.info["energy_J"] < before.info["energy_J"]  # energy released
    assert b.state()["n_snaps"] == 1


def test_move_to_respects_step_limits(sim):
    target = np.array([0.3, 0.5])
    obs = sim.move_to(target)
    np.testing.assert_allclose(obs.r, target, atol=1e-12)
    assert obs.info["substeps"] == 10 and obs.info["reached"]  # 0.1 m / 0.01 m
    part = sim.move_to(np.array([0.3, 0.3]), max_steps=5)
    assert not part.info["reached"]
    np.testing.assert_allclose(part.r, [0.3, 0.45], atol=1e-12)


def test_equilibrium_matches_state_and_does_not_move(sim):
    c_state = sim.apply(np.array([0.004, 0.0])).centerline
    before = sim.state()
    c = sim.equilibrium(sim.ends_from_r(sim.r))
    np.testing.assert_allclose(c, c_state, atol=1e-9)
    c2 = sim.equilibrium(((0.0, 0.0, 0.0), (0.404, 0.401, 0.0)))
    assert c2.shape == (100, 2)
    np.testing.assert_allclose(c2[-1], [0.404, 0.401], atol=1e-9)
    after = sim.state()
    for key in ("r", "ends", "energy_J"):
        assert after[key] == before[key]
    with pytest.raises(InfeasibleCommandError, match="apart"):
        sim.equilibrium(((0.0, 0.0, 0.0), (0.8, 0.0, 0.0)))


def test_sample_r_is_feasible():
    for layout in ("paper_sim", "dual_arm"):
        b = SimBackend(layout=layout)
        rng = np.random.default_rng(0)
        for _ in range(200):
            r = b.sample_r(rng)
            assert r.shape == (b.q,)
            assert np.all(r >= b.r_low) and np.all(r <= b.r_high)
            d = b.end_distance_m(b.ends_from_r(r))
            assert 0.1 * 0.8 <= d <= 0.9 * 0.8


def test_dual_arm_apply_steps():
    b = SimBackend(layout="dual_arm")
    obs = b.reset()
    assert obs.r.shape == (6,)
    rng = np.random.default_rng(1)
    for _ in range(30):
        u = rng.normal(size=6) * np.where(b.dof_is_angular, 0.01, 0.003)
        obs = b.apply(u)
        ends = b.ends_from_r(obs.r)
        c = obs.centerline
        np.testing.assert_allclose(c[0], ends[0, :2], atol=1e-12)
        np.testing.assert_allclose(c[-1], ends[1, :2], atol=1e-9)
        t0 = np.arctan2(*(c[1] - c[0])[::-1])
        assert abs(t0 - ends[0, 2]) < 0.05  # clamped tangent (first segment, h/2 away)
    b.move_to(b.sample_r(rng))
    st = b.state()
    assert set(st) >= {"r", "ends", "energy_J", "n_solves"}
    b.close()


def test_gravity_and_profile_options_run():
    b = SimBackend(gravity_mps2=9.81, stiffness=0.05, stiffness_profile="linear",
                   stiffness_end_ratio=0.5)
    c = b.reset().centerline
    c_flat = SimBackend().reset().centerline
    assert np.max(np.abs(c - c_flat)) > 1e-3
    f = b.end_force_N()
    assert f.shape == (2,) and np.all(np.isfinite(f))


def test_stiffness_values_give_any_profile():
    a = SimBackend(stiffness_values=[1.0, 0.2]).reset().centerline
    b = SimBackend(stiffness_profile="linear", stiffness_end_ratio=0.2).reset().centerline
    np.testing.assert_allclose(a, b, atol=1e-9)
    with pytest.raises(ValueError, match="stiffness_values"):
        SimBackend(stiffness_values=[1.0, -1.0])
    with pytest.raises(ValueError, match=r"r_target must have shape \(q,\) = \(2,\)"):
        b = SimBackend()
        b.reset()
        b.move_to(np.zeros(6))


def test_equilibrium_works_before_reset_and_warm_starts():
    b = SimBackend()
    c1 = b.equilibrium(((0.0, 0.0, 0.0), (0.4, 0.4, 0.0)))
    np.testing.assert_allclose(c1, SimBackend().reset().centerline, atol=1e-9)
    c2 = b.equilibrium(((0.0, 0.0, 0.0), (0.401, 0.4, 0.0)))  # warm-started from c1
    assert np.max(np.abs(c2 - c1)) < 0.01
    assert b.rod_ is not None and b.n_solves_ == 2


@pytest.mark.parametrize("layout", ["paper_sim", "dual_arm"])
def test_step_constraints_are_an_inner_approximation(layout):
    """Every step within the step limits that satisfies the linearised limits is feasible
    for the simulator (with on_infeasible=raise, it is carried out), at poses near the end
    distance limit; and the constraints' exact check agrees with the simulator's."""
    from rodexp.plugins.backends.sim import SimBackend

    b = SimBackend(layout=layout)
    b.reset()
    max_step = np.where(b.dof_is_angular, 0.1, 0.01)
    rng = np.random.default_rng(3)
    # walk towards the distance limit: stretch the rod along its chord
    L = b.rod_length_m
    n_ok = 0
    for _ in range(400):
        cons = b.step_constraints(max_step)
        u = rng.uniform(-max_step, max_step)
        if rng.random() < 0.7:  # mostly steps that stretch
            ends = b.ends_from_r(b.r)
            d = ends[1, :2] - ends[0, :2]
            grow = b._distance_map.T @ (d / np.linalg.norm(d))
            u = np.clip(u + 0.01 * grow, -max_step, max_step)
        A, bb = cons.linear()
        inside = np.all(A @ u <= bb) and np.all(u >= cons.lower) and np.all(u <= cons.upper)
        if not inside:
            continue
        assert cons.violation(u) == 0.0
        b.apply(u)  # raises InfeasibleCommandError if the approximation were not inside
        n_ok += 1
        dist = b.end_distance_m(b.ends_from_r(b.r))
        assert dist <= b.cfg.max_end_distance_ratio * L + 1e-12
    assert n_ok > 50
    lim = b.step_constraints(max_step).distances[0]
    assert lim.r_max - lim.dist < 0.02  # the walk did reach the limit


@pytest.mark.parametrize("layout", ["paper_sim", "dual_arm"])
def test_reset_reuses_the_start_equilibrium(layout):
    """The start pose is solved once per backend: a later reset, after motion and after
    its state was changed in place, gives bit for bit the first reset's rod and solves
    nothing; a new backend gives the same rod too."""
    b = SimBackend(layout=layout)
    first = b.reset()
    theta0 = b.sol_.theta.copy()
    n = b.n_solves_
    assert n == 1
    b.apply(np.full(b.q, 0.004))
    moved = b.n_solves_
    assert moved > n
    b.sol_.theta[:] = 0.0  # in place: must not reach the stored start solution
    b.sol_.points[:] = 0.0
    again = b.reset()
    assert b.n_solves_ == moved  # no new solve for the start pose
    np.testing.assert_array_equal(again.centerline, first.centerline)
    np.testing.assert_array_equal(b.sol_.theta, theta0)
    fresh = SimBackend(layout=layout).reset()
    np.testing.assert_array_equal(fresh.centerline, first.centerline)
