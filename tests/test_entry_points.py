"""A plugin registered through an entry point by a separate, tiny package is found by name."""

import sys

import numpy as np
import pytest

from rodexp import registry


@pytest.fixture
def installed_fixture_package(fixture_site):
    target = fixture_site
    sys.path.insert(0, str(target))
    registry.refresh()
    yield target
    sys.path.remove(str(target))
    registry.refresh()


def test_third_party_plugin_found_by_name(installed_fixture_package):
    assert "fixture_gain" in registry.available("controller")
    spec = registry.get_spec("controller", "fixture_gain")
    assert spec.source == "entry-point:rodexp-fixture-plugin"
    ctrl = registry.create("controller", "fixture_gain", gain=2.0)
    u = ctrl.command(np.zeros(2), np.ones(2), np.eye(2))
    np.testing.assert_allclose(u, [2.0, 2.0])
    with pytest.raises(registry.PluginConfigError, match="allowed: gain"):
        registry.create("controller", "fixture_gain", gian=1.0)
