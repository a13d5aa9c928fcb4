"""Contract suite run over every registered controller: command(s, s*, J) -> u (q,)."""

import numpy as np
import pytest

from rodexp import registry

CONTROLLERS = registry.available("controller")


@pytest.fixture(params=CONTROLLERS)
def controller(request):
    return registry.create("controller", request.param)


@pytest.mark.parametrize("p,q", [(4, 2), (4, 6), (3, 3), (1, 2)])
def test_shape_and_finite(controller, p, q):
    rng = np.random.default_rng(p * 10 + q)
    J = rng.normal(size=(p, q))
    u = np.asarray(controller.command(rng.normal(size=p), rng.normal(size=p), J))
    assert u.shape == (q,)
    assert np.all(np.isfinite(u))


def test_zero_error_gives_zero_command(controller):
    rng = np.random.default_rng(0)
    s = rng.normal(size=4)
    u = controller.command(s, s.copy(), rng.normal(size=(4, 2)))
    np.testing.assert_allclose(u, 0.0, atol=1e-12)


@pytest.mark.parametrize("p,q", [(4, 2), (3, 3)])
def test_command_decreases_error_for_exact_linear_model(controller, p, q):
    """For full-column-rank J and a reachable target, J u points along e: ||e - J u|| < ||e||."""
    rng = np.random.default_rng(7)
    J = rng.normal(size=(p, q))
    e = J @ rng.normal(size=q)
    s = rng.normal(size=p)
    u = controller.command(s, s + e, J)
    assert np.linalg.norm(e - J @ u) < np.linalg.norm(e)


def test_singular_jacobian_gives_finite_command(controller):
    J = np.zeros((4, 2))
    J[:, 0] = 1.0  # rank 1
    u = controller.command(np.zeros(4), np.ones(4), J)
    assert np.all(np.isfinite(u))


def test_shape_mismatch_is_a_clear_error(controller):
    with pytest.raises(ValueError, match="shape"):
        controller.command(np.zeros(4), np.zeros(3), np.zeros((4, 2)))
