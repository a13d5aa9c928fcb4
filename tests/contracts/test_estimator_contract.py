"""Contract suite run over every registered estimator: reset(J0), update(u, y) -> J, J.

Estimators that declare ``needs_backend = True`` (the finite-difference oracle) cannot run
without a simulator and are skipped here; their own tests bind one. Estimators with
``paper_literal = True`` reproduce the paper's formulas and need not reduce the residual
nor recover a map (``r1_paper``, ``sr1_paper`` and ``bfgs_paper`` equal R1, which does;
``dfp_paper`` violates the secant condition and misses the recovery rule, e.g. 8 of 40
draws at 4 x 6).
"""

import functools

import numpy as np
import pytest

from rodexp import registry
from rodexp.plugins.estimators.benchmark import recovery_errors

ESTIMATORS = registry.available("estimator")
SHAPES = [(4, 2), (4, 6), (3, 3), (1, 2)]


@pytest.fixture(params=ESTIMATORS)
def estimator(request):
    cls = registry.get_class("estimator", request.param)
    if getattr(cls, "needs_backend", False):
        pytest.skip(f"estimator {request.param!r} needs a backend (tested with the simulator)")
    return registry.create("estimator", request.param)


@pytest.mark.parametrize("p,q", SHAPES)
def test_reset_update_and_J_shapes(estimator, p, q):
    rng = np.random.default_rng(10 * p + q)
    J0 = rng.normal(size=(p, q))
    estimator.reset(J0)
    np.testing.assert_array_equal(estimator.J, J0)
    for _ in range(5):
        J = estimator.update(1e-2 * rng.normal(size=q), 1e-2 * rng.normal(size=p))
        assert isinstance(J, np.ndarray) and J.shape == (p, q)
        assert np.all(np.isfinite(J))
        np.testing.assert_array_equal(J, estimator.J)


def test_reset_copies_J0_and_J_is_not_a_live_view(estimator):
    J0 = np.ones((4, 2))
    estimator.reset(J0)
    J0[:] = 7.0
    J = estimator.J
    J[:] = -1.0
    np.testing.assert_array_equal(estimator.J, np.ones((4, 2)))


@pytest.mark.parametrize("p,q", SHAPES)
def test_residual_does_not_grow(estimator, p, q):
    """Secant-like estimators: ||y - J_new u|| <= ||y - J_old u|| for every pair."""
    if getattr(estimator, "paper_literal", False):
        pytest.skip("paper-literal formula: no residual guarantee (dfp_paper violates it)")
    rng = np.random.default_rng(100 + 10 * p + q)
    J_true = rng.normal(size=(p, q))
    estimator.reset(rng.normal(size=(p, q)))
    for _ in range(20):
        u = 1e-2 * rng.normal(size=q)
        y = J_true @ u + 1e-4 * rng.normal(size=p)
        J_old = estimator.J
        J_new = estimator.update(u, y)
        before = np.linalg.norm(y - J_old @ u)
        assert np.linalg.norm(y - J_new @ u) <= before * (1 + 1e-9) + 1e-15


@pytest.mark.parametrize(
    "u,y", [(np.zeros(2), np.zeros(4)), (np.full(2, 1e-300), np.full(4, 1e-300))]
)
def test_degenerate_moves_keep_J_finite(estimator, u, y):
    J0 = np.arange(8.0).reshape(4, 2)
    estimator.reset(J0)
    J = estimator.update(u, y)
    assert np.all(np.isfinite(J))


def test_update_before_reset_is_a_clear_error(estimator):
    with pytest.raises(RuntimeError, match="reset"):
        estimator.update(np.zeros(2), np.zeros(4))


def test_shape_mismatch_is_a_clear_error(estimator):
    estimator.reset(np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"u must have shape \(q,\) = \(2,\), got \(3,\)"):
        estimator.update(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match=r"y must have shape \(p,\) = \(4,\), got \(5,\)"):
        estimator.update(np.zeros(2), np.zeros(5))


def test_bad_J0_is_a_clear_error(estimator):
    with pytest.raises(ValueError, match="J0"):
        estimator.reset(np.zeros(4))
    with pytest.raises(ValueError, match="finite"):
        estimator.reset(np.full((4, 2), np.nan))


# ----------------------------------------------------------------------------- recovery

RECOVERY_SHAPES = [(4, 2), (3, 3), (4, 6), (6, 6)]
RECOVERY_DRAWS = 40
RECOVERY_TOL = 1e-2


@functools.cache
def _n_recovered(name: str, p: int, q: int) -> int:
    errs = recovery_errors(functools.partial(registry.create, "estimator", name), p, q,
                           n_draws=RECOVERY_DRAWS, seed=2026)
    return int(np.sum(errs <= RECOVERY_TOL))


@pytest.mark.parametrize("name", ESTIMATORS)
@pytest.mark.parametrize("p,q", RECOVERY_SHAPES)
def test_recovers_a_random_linear_map_draw_by_draw(name, p, q):
    """The recovery rule (issue 15): from the true map plus noise 0.3, after 60 random moves
    of 1 cm, the relative error is <= 1e-2 in at least 95 % of 40 seeded draws, and in at
    least as many draws as R1 (one draw of slack for rounding on other BLAS kernels)."""
    cls = registry.get_class("estimator", name)
    if getattr(cls, "needs_backend", False):
        pytest.skip(f"estimator {name!r} needs a backend")
    if getattr(cls, "paper_literal", False):
        pytest.skip(f"{name!r} is a paper-literal formula: no recovery guarantee")
    n_ok = _n_recovered(name, p, q)
    assert n_ok >= 0.95 * RECOVERY_DRAWS, (name, p, q, n_ok)
    assert n_ok >= _n_recovered("r1", p, q) - 1, (name, p, q, n_ok, _n_recovered("r1", p, q))
