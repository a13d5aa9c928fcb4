"""Contract suite run over every registered backend (created with its defaults)."""

import numpy as np
import pytest

from rodexp import registry
from rodexp.interfaces import Observation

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
