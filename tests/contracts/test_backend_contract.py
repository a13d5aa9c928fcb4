"""Contract suite run over every registered backend (created with its defaults)."""

import numpy as np
import pytest

from rodexp import registry
from rodexp.interfaces import (
    AngularDofs,
    Backend,
    ConstrainedBackend,
    KnownRodLength,
    MovingBackend,
    Observation,
    PeriodLimitedBackend,
    RecordingBackend,
    RodexpError,
    SamplingBackend,
    SimulatorTruth,
    StepConstraints,
    WatchdogBackend,
    angular_mask,
)

BACKENDS = registry.available("backend")


@pytest.fixture(params=BACKENDS)
def backend(request):
    b = registry.create("backend", request.param)
    yield b
    b.close()


def test_reset_gives_an_observation(backend):
    obs = backend.reset(seed=0)
    assert isinstance(obs, Observation)
    r = np.asarray(obs.r)
    assert r.shape == (backend.q,) and np.all(np.isfinite(r))
    assert obs.centerline is not None or obs.image is not None
    if obs.centerline is not None:
        c = np.asarray(obs.centerline)
        assert c.ndim == 2 and c.shape[1] == 2 and np.all(np.isfinite(c))
    assert len(backend.dof_is_angular) == backend.q


def test_reset_is_deterministic(backend):
    a = backend.reset(seed=0)
    b = backend.reset(seed=0)
    np.testing.assert_array_equal(a.r, b.r)
    if a.centerline is not None:
        np.testing.assert_allclose(a.centerline, b.centerline, atol=1e-12)


def test_apply_moves_by_u(backend):
    obs0 = backend.reset(seed=0)
    u = np.where(np.asarray(backend.dof_is_angular, bool), 0.01, 0.002)
    obs = backend.apply(u)
    np.testing.assert_allclose(np.asarray(obs.r) - np.asarray(obs0.r), u, atol=1e-12)
    obs = backend.apply(-u)
    np.testing.assert_allclose(obs.r, obs0.r, atol=1e-12)
    if obs.centerline is not None:
        np.testing.assert_allclose(obs.centerline, obs0.centerline, atol=1e-6)


def test_apply_rejects_bad_commands(backend):
    backend.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        backend.apply(np.zeros(backend.q + 1))
    bad = np.zeros(backend.q)
    bad[0] = np.nan
    with pytest.raises(ValueError):
        backend.apply(bad)


def test_close_is_idempotent(backend):
    backend.reset(seed=0)
    backend.close()
    backend.close()


# -- the optional abilities (rodexp.interfaces): a backend that declares one carries it out ----

ABILITIES = (AngularDofs, KnownRodLength, SamplingBackend, MovingBackend, ConstrainedBackend,
             WatchdogBackend, SimulatorTruth, RecordingBackend, PeriodLimitedBackend)


def _declares(backend, ability):
    if not isinstance(backend, ability):
        pytest.skip(f"{type(backend).__name__} does not declare {ability.__name__}")


def _max_step(backend):
    return np.where(angular_mask(backend), 0.05, 0.01)


def test_every_builtin_backend_declares_the_abilities_the_tasks_use(backend):
    # the three built-in backends serve every task: none of them may lose an ability silently
    name = type(backend).__name__
    if name in ("SimBackend", "ElasticaBackend", "UR5Backend"):
        missing = [a.__name__ for a in ABILITIES[:5] if not isinstance(backend, a)]
        assert missing == [], f"{name} lost {missing}"


def test_dof_is_angular_is_one_bool_per_dof(backend):
    _declares(backend, AngularDofs)
    mask = np.asarray(backend.dof_is_angular)
    assert mask.shape == (backend.q,) and mask.dtype == bool
    np.testing.assert_array_equal(angular_mask(backend), mask)


def test_rod_length_is_the_length_of_the_observed_rod(backend):
    _declares(backend, KnownRodLength)
    L = float(backend.rod_length_m)
    assert np.isfinite(L) and L > 0
    obs = backend.reset(seed=0)
    if obs.centerline is not None:  # the polyline through N points is a hair shorter
        arc = float(np.sum(np.linalg.norm(np.diff(np.asarray(obs.centerline), axis=0), axis=1)))
        assert 0.99 * L <= arc <= L * (1 + 1e-9), (arc, L)


def test_sample_r_draws_reproducible_feasible_poses(backend):
    _declares(backend, SamplingBackend)
    obs0 = backend.reset(seed=0)
    a = [np.asarray(backend.sample_r(np.random.default_rng(7)), float) for _ in range(2)]
    b = np.asarray(backend.sample_r(np.random.default_rng(8)), float)
    assert a[0].shape == (backend.q,) and np.all(np.isfinite(a[0]))
    np.testing.assert_array_equal(a[0], a[1])
    assert np.max(np.abs(a[0] - b)) > 1e-6
    if isinstance(backend, MovingBackend):  # a sampled pose can be reached
        obs = backend.move_to(a[0])
        np.testing.assert_allclose(obs.r, a[0], atol=1e-9)
    if isinstance(backend, ConstrainedBackend):  # and is inside the limits
        assert backend.step_constraints(_max_step(backend)).zero_feasible
    assert np.asarray(obs0.r).shape == (backend.q,)


def test_move_to_reaches_the_pose_within_the_step_budget(backend):
    _declares(backend, MovingBackend)
    r0 = np.asarray(backend.reset(seed=0).r, float)
    target = r0 + np.where(angular_mask(backend), 0.02, 0.004)
    obs = backend.move_to(target)
    np.testing.assert_allclose(obs.r, target, atol=1e-9)
    back = backend.move_to(r0, max_steps=0)  # no increment allowed: stays where it is
    np.testing.assert_allclose(back.r, target, atol=1e-9)
    np.testing.assert_allclose(backend.move_to(r0).r, r0, atol=1e-9)


def test_step_constraints_describe_the_current_pose(backend):
    _declares(backend, ConstrainedBackend)
    backend.reset(seed=0)
    max_step = _max_step(backend)
    cons = backend.step_constraints(max_step)
    assert isinstance(cons, StepConstraints)
    assert cons.lower.shape == cons.upper.shape == (backend.q,)
    assert cons.zero_feasible and cons.violation(np.zeros(backend.q)) == 0.0
    assert np.all(cons.max_step <= max_step + 1e-15)


def test_simulator_truth_agrees_with_the_observed_rod(backend):
    _declares(backend, SimulatorTruth)
    obs = backend.reset(seed=0)
    u = np.where(angular_mask(backend), 0.02, 0.004)
    obs = backend.apply(u)
    ends = np.asarray(backend.ends_from_r(obs.r))
    assert ends.shape == (2, 3)
    if obs.centerline is not None:
        c = np.asarray(obs.centerline)
        # the centerline runs from gripper 0 to gripper 1
        np.testing.assert_allclose(c[[0, -1]], ends[:, :2], atol=1e-6)
        # the static equilibrium of these ends is the shape the rod settled in
        np.testing.assert_allclose(backend.equilibrium(ends), c, atol=1e-3)
        np.testing.assert_array_equal(backend.apply(np.zeros(backend.q)).r, obs.r)


def test_report_lost_stops_motion_until_reset(backend):
    _declares(backend, WatchdogBackend)
    backend.reset(seed=0)
    u = np.where(angular_mask(backend), 0.01, 0.002)
    backend.report_lost("contract test")
    with pytest.raises(RodexpError):
        backend.apply(u)
    obs0 = backend.reset(seed=0)
    np.testing.assert_allclose(np.asarray(backend.apply(u).r) - obs0.r, u, atol=1e-12)


def test_set_record_dir_records_what_the_backend_saw(backend, tmp_path):
    _declares(backend, RecordingBackend)
    backend.set_record_dir(tmp_path / "rec")
    backend.reset(seed=0)
    backend.apply(np.where(angular_mask(backend), 0.01, 0.002))
    backend.set_record_dir(None)
    assert any((tmp_path / "rec").rglob("*")), "nothing recorded"


def test_step_limit_lets_a_smaller_step_through(backend):
    _declares(backend, PeriodLimitedBackend)
    limit = np.asarray(backend.step_limit, float)
    assert limit.shape == (backend.q,) and np.all(limit > 0)
    obs0 = backend.reset(seed=0)
    u = 0.5 * limit
    np.testing.assert_allclose(np.asarray(backend.apply(u).r) - obs0.r, u, atol=1e-6)


def test_an_object_without_an_ability_is_not_taken_for_one():
    class Bare:
        q = 2

        def reset(self, seed=None):
            return Observation(np.zeros(2), np.zeros((3, 2)))

        def apply(self, u):
            return self.reset()

        def close(self):
            pass

    bare = Bare()
    assert isinstance(bare, Backend)
    assert not any(isinstance(bare, a) for a in ABILITIES)
    np.testing.assert_array_equal(angular_mask(bare), [False, False])
