"""MPC (paper eq. 32-34): the closed forms against a numerical minimisation of the cost."""

import numpy as np
import pytest
from scipy.optimize import minimize

from rodexp import registry
from rodexp.plugins.controllers.mpc import _int_w, _int_w2, mpc_coefficients


def cost(u, e, J, H, alpha, rho, Q):
    """Eq. 32 (without the 1/2), the discrete sum over w = 0..H."""
    beta = np.exp(-rho)
    total = u @ Q @ u
    for w in range(H + 1):
        r = (1 - beta**w) * e - w * J @ u
        total += alpha**w * r @ r
    return total


@pytest.mark.parametrize("alpha", [1.0, 0.9, 0.5])
@pytest.mark.parametrize("p,q", [(4, 2), (4, 6), (3, 3)])
def test_discrete_form_is_the_exact_minimiser_of_eq32(alpha, p, q):
    rng = np.random.default_rng(int(alpha * 10) + p + q)
    J = rng.normal(size=(p, q))
    e = rng.normal(size=p)
    H, rho, qw = 5, 0.7, 1e-2
    ctrl = registry.create("controller", "mpc", H=H, alpha=alpha, rho=rho, q_weight=qw)
    u = ctrl.command(np.zeros(p), e, J)
    Q = qw * np.eye(q)
    # eq. 32 is a linear least-squares problem: stack its residuals and solve it directly
    beta = np.exp(-rho)
    rows = [np.sqrt(alpha**w) * w * J for w in range(H + 1)] + [np.sqrt(qw) * np.eye(q)]
    rhs = [np.sqrt(alpha**w) * (1 - beta**w) * e for w in range(H + 1)] + [np.zeros(q)]
    u_ls = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    np.testing.assert_allclose(u, u_ls, rtol=1e-8, atol=1e-12)
    res = minimize(cost, np.zeros(q), args=(e, J, H, alpha, rho, Q), method="BFGS")
    assert cost(u, e, J, H, alpha, rho, Q) <= res.fun + 1e-12


@pytest.mark.parametrize("x", [0.3, 0.8, 0.99, 0.999999])
def test_integral_coefficients_match_quadrature(x):
    from scipy.integrate import quad

    H = 6.0
    assert _int_w(H, x) == pytest.approx(quad(lambda w: w * x**w, 0, H)[0], rel=1e-6)
    assert _int_w2(H, x) == pytest.approx(quad(lambda w: w**2 * x**w, 0, H)[0], rel=1e-6)


def test_alpha_one_uses_the_limits_and_is_continuous():
    """Eq. 34 divides by ln(alpha) = 0 at alpha = 1: rodexp uses a = H^3/3, b = H^2/2."""
    H, rho = 6, 1.0
    A1, B1 = mpc_coefficients(H, 1.0, rho, "integral")
    assert A1 == pytest.approx(H**3 / 3)
    A2, B2 = mpc_coefficients(H, 1 - 1e-7, rho, "integral")
    assert A2 == pytest.approx(A1, rel=1e-5) and B2 == pytest.approx(B1, rel=1e-5)


def test_paper_form_equals_integral_form_for_full_column_rank_J():
    rng = np.random.default_rng(3)
    J = rng.normal(size=(4, 2))
    e = rng.normal(size=4)
    kw = dict(H=5, alpha=0.9, rho=1.0, q_weight=1e-3)
    u_int = registry.create("controller", "mpc", form="integral", **kw).command(0 * e, e, J)
    u_pap = registry.create("controller", "mpc", form="paper", constraints="none",
                            **kw).command(0 * e, e, J)
    np.testing.assert_allclose(u_pap, u_int, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("bad", [dict(alpha=0.0), dict(alpha=1.5), dict(rho=0.0), dict(H=0),
                                 dict(form="magic"), dict(q_weight=0.0)])
def test_bad_parameters_fail_with_their_name(bad):
    with pytest.raises(registry.PluginConfigError, match=list(bad)[0]):
        registry.create("controller", "mpc", **bad)


def test_q_diag_must_match_q():
    ctrl = registry.create("controller", "mpc", Q_diag=[1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="Q_diag has 3 entries, the robot has q=2"):
        ctrl.command(np.zeros(4), np.ones(4), np.ones((4, 2)))


def test_pinv_servo_is_damped_least_squares():
    rng = np.random.default_rng(1)
    J = rng.normal(size=(4, 2))
    e = rng.normal(size=4)
    u = registry.create("controller", "pinv", gain=0.5, damping=0.0).command(0 * e, e, J)
    np.testing.assert_allclose(u, 0.5 * np.linalg.pinv(J) @ e, rtol=1e-10)


# -- limits inside the controller (constraints=qp) ------------------------------------------

def _cons(q, lower, upper, A=None, b=None, max_step=1.0):
    from rodexp.interfaces import StepConstraints

    A = np.zeros((0, q)) if A is None else np.atleast_2d(A)
    b = np.zeros(0) if b is None else np.atleast_1d(b)
    return StepConstraints(np.full(q, lower) if np.isscalar(lower) else np.asarray(lower),
                           np.full(q, upper) if np.isscalar(upper) else np.asarray(upper),
                           A, b, np.full(q, max_step))


@pytest.mark.parametrize("p,q", [(4, 2), (6, 6), (4, 6)])
def test_qp_equals_the_closed_form_when_no_limit_binds(p, q):
    rng = np.random.default_rng(p * q)
    J, e = rng.normal(size=(p, q)), 1e-3 * rng.normal(size=p)
    qp = registry.create("controller", "mpc")
    free = registry.create("controller", "mpc", constraints="none")
    u_free = free.command(np.zeros(p), e, J)
    u = qp.command(np.zeros(p), e, J, constraints=_cons(q, -1.0, 1.0, max_step=10.0))
    np.testing.assert_allclose(u, u_free, rtol=1e-9, atol=1e-13)


@pytest.mark.parametrize("p,q", [(4, 2), (6, 6)])
def test_qp_keeps_every_limit_and_matches_another_solver(p, q):
    rng = np.random.default_rng(10 + p * q)
    ctrl = registry.create("controller", "mpc")
    ref = registry.create("controller", "mpc", solver="clarabel")
    for _ in range(20):
        J, e = rng.normal(size=(p, q)), rng.normal(size=p)
        lower, upper = -rng.uniform(0, 0.02, q), rng.uniform(0, 0.02, q)
        A, b = rng.normal(size=(2, q)), rng.uniform(0.0, 0.01, 2)
        cons = _cons(q, lower, upper, A, b, max_step=1.0)  # no per-step limit binds
        u = ctrl.command(np.zeros(p), e, J, constraints=cons)
        assert cons.violation(u) < 1e-12
        np.testing.assert_allclose(u, ref.command(np.zeros(p), e, J, constraints=cons),
                                   atol=1e-6)


def test_qp_step_is_scaled_to_the_step_limits_with_its_direction():
    J, e = np.eye(2), np.array([1.0, 0.3])
    ctrl = registry.create("controller", "mpc")
    big = ctrl.command(np.zeros(2), e, J, constraints=_cons(2, -10.0, [10.0, 0.05],
                                                            max_step=100.0))
    u = ctrl.command(np.zeros(2), e, J, constraints=_cons(2, -10.0, [10.0, 0.05],
                                                          max_step=0.01))
    assert np.max(np.abs(u)) == pytest.approx(0.01)
    np.testing.assert_allclose(u / np.linalg.norm(u), big / np.linalg.norm(big), atol=1e-9)


def test_paper_form_refuses_constraints():
    from rodexp.registry import PluginConfigError

    with pytest.raises((ValueError, PluginConfigError), match="constraints=none"):
        registry.create("controller", "mpc", form="paper")
    registry.create("controller", "mpc", form="paper", constraints="none")


@pytest.mark.parametrize("max_step", [0.01, 1.0])
def test_qp_keeps_the_end_distance_for_any_step_limit(max_step):
    """On the simulator with on_infeasible=raise, the constrained MPC never commands a step
    that overstretches the rod, with 1 cm steps and with steps that never bind (1 m)."""
    from rodexp import loop
    from rodexp.plugins.backends.sim import SimBackend

    b = SimBackend(layout="paper_sim")
    obs = b.reset()
    ctrl = registry.create("controller", "mpc")
    cfg = loop.ServoConfig(max_linear_step_m=max_step)
    ms = np.full(2, max_step)
    J = np.eye(2)
    for _ in range(60):  # push the gripper away from the clamp, along its chord
        r = obs.r
        s, s_star = np.zeros(2), 10.0 * r / np.linalg.norm(r)
        cons = b.step_constraints(ms)
        u_raw = ctrl.command(s, s_star, J, constraints=cons)
        u, _ = loop.saturate(u_raw, np.zeros(2, bool), cfg.max_linear_step_m, 0.1)
        assert cons.violation(u) <= 1e-12
        obs = b.apply(u)  # raises InfeasibleCommandError on an overstretching step
    d = b.end_distance_m(b.ends_from_r(b.r))
    assert d > 0.99 * b.cfg.max_end_distance_ratio * b.rod_length_m  # it got to the limit


@pytest.mark.parametrize("J", [
    [[2.56721e5, 2.12397e5, 1.73884641e-242]],  # found by hypothesis: LU gave +-inf
    [[9.2e-234, 1.80371e5, 2.02542e5, 0, 0], [1, 0, 0, 1, 0]],
])
def test_closed_form_stays_finite_on_entries_of_wildly_different_size(J):
    J = np.array(J, dtype=float)
    p = J.shape[0]
    for constraints in ("none", "qp"):
        u = registry.create("controller", "mpc", constraints=constraints).command(
            np.zeros(p), np.ones(p), J)
        assert u.shape == (J.shape[1],) and np.all(np.isfinite(u))


def test_warm_start_gives_quadprogs_commands_on_the_dual_arm_cell():
    """The warm-started active set (warm_start=true) and quadprog alone (the default) give
    the same command from the same inputs, to 1e-9 relative, along a servo run on the
    dual-arm simulator pushed against its stretch limit; the warm start solves most QPs."""
    from rodexp.plugins.backends.sim import SimBackend

    b = SimBackend(layout="dual_arm")
    obs = b.reset(seed=0)
    warm = registry.create("controller", "mpc", warm_start=True)
    cold = registry.create("controller", "mpc")
    q = b.q
    rng = np.random.default_rng(4)
    J = rng.normal(size=(6, q))
    s_star = 5.0 * rng.normal(size=6)  # far: the unscaled steps reach the limits
    ms = np.where(np.asarray(b.dof_is_angular, bool), 0.1, 0.01)
    s = np.zeros(6)
    worst = 0.0
    for _ in range(40):
        cons = b.step_constraints(ms)
        u = warm.command(s, s_star, J, constraints=cons)
        v = cold.command(s, s_star, J, constraints=cons)
        worst = max(worst, float(np.max(np.abs(u - v)) / max(np.max(np.abs(v)), 1e-300)))
        assert cons.violation(u) <= 1e-12
        obs = b.apply(u)
        s = s + J @ u  # the linear model's features
    assert worst < 1e-9
    assert getattr(cold, "active_", None) is None
    assert warm.active_.n_solves >= 40 and warm.active_.accept_rate > 0.5, warm.active_
    assert obs.r.shape == (q,)
