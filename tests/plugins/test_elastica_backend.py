"""The ``elastica`` backend: the sim's contract and geometry on a dynamic Cosserat rod, the
compiled loop against PyElastica's own stepper, settling, snap-through, infeasible commands.

Small rods (few elements) keep these short; cross-validation of the static shapes is in
``test_elastica_xval.py``."""

from __future__ import annotations

import numpy as np
import pytest

from rodexp import registry
from rodexp.interfaces import Backend, InfeasibleCommandError
from rodexp.plugins.backends.elastica import ElasticaBackend
from rodexp.plugins.backends.sim import SimBackend

L = 0.8


@pytest.fixture(scope="module")
def ela() -> ElasticaBackend:
    b = ElasticaBackend()
    b.reset()
    return b


def test_defaults_share_the_sims_contract_and_geometry(ela):
    sim = SimBackend()
    assert isinstance(ela, Backend) and isinstance(ela, SimBackend)
    assert ela.q == 2 and ela.dof_names == sim.dof_names == ["x1", "y1"]
    assert ela.rod_length_m == L and ela.n_points == 100
    np.testing.assert_array_equal(ela.r_low, sim.r_low)
    np.testing.assert_array_equal(ela.r_high, sim.r_high)
    obs = ela.reset()
    c = obs.centerline
    assert c.shape == (100, 2)
    np.testing.assert_allclose(c[0], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(c[-1], [0.4, 0.4], atol=1e-12)
    assert obs.info["settled"]
    # the same start shape as the sim within 1 % of L (stretch_ratio 1e4 stretches ~0.5 %)
    c_sim = sim.reset().centerline
    err = np.linalg.norm(c - c_sim, axis=1).max()
    assert err < 0.01 * L
    # the same limits for the QP controller, the same random poses
    sim_cons, ela_cons = sim.step_constraints(np.array([0.01, 0.01])), ela.step_constraints(
        np.array([0.01, 0.01]))
    for k in ("lower", "upper", "A", "b"):
        np.testing.assert_allclose(getattr(ela_cons, k), getattr(sim_cons, k), atol=1e-15)
    r1 = ela.sample_r(np.random.default_rng(5))
    np.testing.assert_array_equal(r1, sim.sample_r(np.random.default_rng(5)))
    assert registry.create("backend", "elastica", layout="dual_arm").q == 6


def test_config_errors_name_the_problem():
    with pytest.raises(ValueError, match="integrator must be 'fused' or 'pyelastica'"):
        ElasticaBackend(integrator="rk4")
    with pytest.raises(ValueError, match="n_elements must be 0"):
        ElasticaBackend(n_elements=2)
    with pytest.raises(ValueError, match="cfl must be in"):
        ElasticaBackend(cfl=1.5)
    with pytest.raises(ValueError, match="unknown layout"):
        ElasticaBackend(layout="tri_arm")
    with pytest.raises(registry.PluginConfigError, match="stretch_ratio"):
        registry.create("backend", "elastica", strech_ratio=1.0)
    with pytest.raises(RuntimeError, match="reset"):
        ElasticaBackend().apply(np.zeros(2))


def test_apply_moves_settles_and_reports(ela):
    c = ela.cfg
    obs0 = ela.reset()
    obs = ela.apply(np.array([0.003, -0.002]))
    info = obs.info
    np.testing.assert_allclose(obs.r, [0.403, 0.398], atol=1e-15)
    np.testing.assert_allclose(obs.centerline[-1], obs.r, atol=1e-12)
    assert info["substeps"] == 1 and info["settled"] and not info["snapped"]
    assert info["sim_time_s"] == pytest.approx(c.control_period_s + info["settle_s"])
    assert info["time_steps"] == info["motion_steps"] + info["settle_steps"]
    assert 0 < info["settle_s"] < c.settle_max_s
    assert info["final_speed_mps"] / ela.params.decay_rate < 1e-6
    assert 0 < info["max_stretch"] < 0.01 and np.isfinite(info["energy_J"])
    assert 0 < info["dissipated_J"] < 0.01 * ela.energy_scale_J  # quasi-static
    # the shape moved continuously: no point further than a few gripper steps
    assert np.max(np.linalg.norm(obs.centerline - obs0.centerline, axis=1)) < 0.02
    obs = ela.apply(np.array([0.025, 0.0]))  # > max_step_m: three control periods
    assert obs.info["substeps"] == 3 and obs.info["motion_steps"] == int(
        np.ceil(3 * c.control_period_s / ela.dt_s - 1e-9))


def test_fused_loop_equals_pyelastica_stepper():
    """The compiled loop does what PyElastica's PositionVerlet does with the same constraints,
    gravity, clamping couples and AnalyticalLinearDamper: the same trajectory."""
    kw = dict(n_elements=8, n_points=9, gravity_mps2=9.81, stiffness=0.2, settle_tol_m=0.0,
              settle_max_s=0.005, reset_settle_max_s=0.005, layout="dual_arm")
    a = ElasticaBackend(integrator="fused", **kw)
    b = ElasticaBackend(integrator="pyelastica", **kw)
    oa, ob = a.reset(), b.reset()
    np.testing.assert_allclose(oa.centerline, ob.centerline, atol=1e-10)
    u = np.array([0.004, -0.003, 0.05, -0.002, 0.004, -0.03])
    oa, ob = a.apply(u), b.apply(u)
    assert oa.info["time_steps"] == ob.info["time_steps"] > 100
    np.testing.assert_allclose(oa.centerline, ob.centerline, atol=1e-10)
    np.testing.assert_allclose(a.cosserat_.rod.velocity_collection,
                               b.cosserat_.rod.velocity_collection, atol=1e-8)
    assert oa.info["energy_J"] == pytest.approx(ob.info["energy_J"], rel=1e-9)


def test_omega_sign_and_plane():
    """w_1 > 0 (material frame, d1 = e_z) turns an element counter-clockwise."""
    from elastica.rod.data_structures import overload_operator_kinematic_numba

    from rodexp.plugins.backends.elastica._fused import OMEGA_SIGN
    from rodexp.plugins.backends.elastica.rod import directors_from_angles

    Q = directors_from_angles(np.array([0.3]))
    w = np.array([[1.0], [0.0], [0.0]])
    overload_operator_kinematic_numba(0.01, np.zeros((3, 2)), Q, np.zeros((3, 2)), w)
    assert np.arctan2(Q[2, 1, 0], Q[2, 0, 0]) == pytest.approx(0.3 + OMEGA_SIGN * 0.01, abs=1e-12)
    np.testing.assert_allclose(Q[0, :, 0], [0.0, 0.0, 1.0], atol=1e-15)


def test_gripper_turn_is_followed_by_the_end_tangent():
    """The clamping hinges (stiffness EI / (dx / 2)) are the sim's clamped ends: after a turn
    of both grippers the end elements' angles are the sim's at the same resolution."""
    b = ElasticaBackend(layout="dual_arm", n_elements=24, stretch_ratio=1e5)
    b.reset()
    obs = b.apply(np.array([0.0, 0.0, 0.05, 0.0, 0.0, -0.05]))
    th = b.cosserat_.element_angles()
    ends = b.ends_from_r(obs.r)
    th_sim = b._guess_model().solve((tuple(ends[0]), tuple(ends[1]))).theta
    assert abs(th[0] - th_sim[0]) < 0.005 and abs(th[-1] - th_sim[-1]) < 0.005
    assert abs(th[0] - ends[0, 2]) > 0.02  # the element's midpoint, dx / 2 from the clamp
    np.testing.assert_allclose(obs.centerline[0], ends[0, :2], atol=1e-12)
    np.testing.assert_allclose(obs.centerline[-1], ends[1, :2], atol=1e-12)


def test_settle_tolerance_bounds_the_distance_to_static():
    """The shape settled to settle_tol_m is within a few tolerances of one settled far
    longer; settle_tol_m = 0 settles for exactly settle_max_s."""
    u = np.array([0.008, -0.006])
    out = {}
    for tol in (1e-5, 1e-10):
        b = ElasticaBackend(n_elements=24, settle_tol_m=tol, reset_settle_max_s=2.0)
        b.reset()
        out[tol] = b.apply(u)
    err = np.abs(out[1e-5].centerline - out[1e-10].centerline).max()
    assert err < 5e-5 and out[1e-5].info["settle_s"] < out[1e-10].info["settle_s"]
    b = ElasticaBackend(n_elements=24, settle_tol_m=0.0, settle_max_s=0.03)
    b.reset()
    info = b.apply(u).info
    assert info["settle_s"] == pytest.approx(0.03, abs=b.dt_s)
    assert info["final_speed_mps"] > 0


def test_settled_shape_does_not_depend_on_the_gripper_speed():
    """The observation is static: a command carried out in 20 ms or in 100 ms of simulated
    time settles to the same shape (to a few settle tolerances)."""
    u = np.array([0.006, 0.009])
    out = []
    for period in (0.02, 0.1):
        b = ElasticaBackend(n_elements=24, control_period_s=period, settle_tol_m=1e-8)
        b.reset()
        out.append(b.apply(u).centerline)
    assert np.abs(out[0] - out[1]).max() < 1e-6


def test_infeasible_commands_as_in_sim(ela):
    ela.reset()
    before = ela.state()
    msg = r"rod ends 0\.92\d* m apart on a 0\.8 m rod \(max allowed 0\.792 m\)"
    with pytest.raises(InfeasibleCommandError, match=msg):
        ela.apply(np.array([0.2, 0.3]))
    with pytest.raises(InfeasibleCommandError, match="outside the workspace"):
        ela.apply(np.array([-0.5, 0.0]))
    assert ela.state() == before
    b = ElasticaBackend(on_infeasible="clamp", n_elements=24)
    b.reset()
    obs = b.apply(np.array([0.0, -0.55]))  # y1 = -0.15 < -0.1: clipped to the box
    assert obs.info["clamped"] and obs.r[1] == pytest.approx(-0.1, abs=1e-15)
    assert obs.info["substeps"] == 50 and obs.info["settled"]
    np.testing.assert_allclose(obs.info["u_applied"], obs.r - [0.4, 0.4])


def test_move_to_and_equilibrium():
    b = ElasticaBackend(n_elements=24)
    with pytest.raises(InfeasibleCommandError, match="apart"):
        b.equilibrium(((0.0, 0.0, 0.0), (0.8, 0.0, 0.0)))
    c_cold = b.equilibrium(((0.0, 0.0, 0.0), (0.4, 0.4, 0.0)))  # before reset: cold
    obs = b.reset()
    np.testing.assert_allclose(c_cold, obs.centerline, atol=1e-5)
    obs = b.move_to(np.array([0.3, 0.5]))
    np.testing.assert_allclose(obs.r, [0.3, 0.5], atol=1e-15)
    assert obs.info["substeps"] == 10 and obs.info["reached"] and obs.info["settled"]
    # ten periods of motion dissipate more than one, but no period snaps
    assert not obs.info["snapped"]
    assert obs.info["max_period_dissipated_J"] < 0.1 * b.energy_scale_J
    before = b.state()
    c_here = b.equilibrium(b.ends_from_r(b.r))
    np.testing.assert_allclose(c_here, obs.centerline, atol=1e-5)
    c_next = b.equilibrium(((0.0, 0.0, 0.0), (0.304, 0.5, 0.0)))
    np.testing.assert_allclose(c_next[-1], [0.304, 0.5], atol=1e-12)
    assert np.max(np.abs(c_next - c_here)) < 0.02
    assert b.state() == before  # equilibrium() leaves the state alone
    np.testing.assert_allclose(b.apply(np.zeros(2)).centerline, obs.centerline, atol=1e-5)


def test_gravity_and_profile_match_the_sim():
    """The same parameters mean the same rod: gravity sag and a stiffness profile give the
    sim's static shape within 0.3 % of L (stretch_ratio 1e5)."""
    for kw in (dict(gravity_mps2=9.81, stiffness=0.05),
               dict(stiffness_profile="linear", stiffness_end_ratio=0.3)):
        c_sim = SimBackend(**kw).reset().centerline
        b = ElasticaBackend(stretch_ratio=1e5, **kw)
        c = b.reset().centerline
        assert np.linalg.norm(c - c_sim, axis=1).max() < 0.003 * L, kw
        f = b.end_force_N()
        assert f.shape == (2,) and np.all(np.isfinite(f))
    c_flat = ElasticaBackend(stretch_ratio=1e5).reset().centerline
    assert np.abs(c - c_flat).max() > 1e-3


def test_end_force_matches_the_sim():
    sim = SimBackend()
    sim.reset()
    b = ElasticaBackend(stretch_ratio=1e5)
    b.reset()
    f_sim, f = sim.end_force_N(), b.end_force_N()
    assert np.linalg.norm(f - f_sim) < 0.02 * np.linalg.norm(f_sim)


def test_image_observation_uses_the_sim_camera():
    from rodexp.plugins.backends.sim.camera import Camera

    b = ElasticaBackend(observation="image", n_elements=24)
    obs = b.reset()
    assert obs.image.shape == (480, 640, 3)
    img, _ = Camera(b.cfg.camera).render(obs.centerline, b.ends_,
                                         rng=np.random.default_rng(b.cfg.camera.seed))
    np.testing.assert_array_equal(obs.image, img)
    assert obs.info["reference_px"].shape == (2,)


@pytest.mark.slow
def test_snap_through_is_flagged_and_releases_energy():
    """The sim's snap-through case (turning one clamp of an arch, ends 0.5 m apart): the
    dynamic rod snaps once, to the other side, with energy released."""
    b = ElasticaBackend(layout="custom", end0_dofs=[], end1_dofs=["theta"],
                        end0_start=[0.0, 0.0, 0.0], end1_start=[0.5, 0.0, 0.0],
                        theta_range_rad=4.0, n_elements=24)
    obs = b.reset()
    assert obs.centerline[:, 1].mean() > 0.1
    snaps, prev = [], obs
    for _ in range(40):
        obs = b.apply(np.array([0.05]))
        if obs.info["snapped"]:
            snaps.append((prev, obs))
        prev = obs
    assert len(snaps) == 1
    before, after = snaps[0]
    assert 0.8 < after.r[0] < 1.4
    assert after.centerline[:, 1].mean() < -0.05
    assert after.info["energy_J"] < before.info["energy_J"]
    assert after.info["max_period_dissipated_J"] > 5 * b.energy_scale_J
    assert before.info["dissipated_J"] < 0.1 * b.energy_scale_J
