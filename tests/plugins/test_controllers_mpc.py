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
    u_pap = registry.create("controller", "mpc", form="paper", **kw).command(0 * e, e, J)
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
