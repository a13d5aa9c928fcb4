"""The plugin registry: register, create, unknown names, bad params, entry points."""

from dataclasses import dataclass, field

import pytest

from rodexp import registry
from rodexp.interfaces import Plugin


class Toy(Plugin):
    @dataclass
    class Config:
        gain: float = 0.5
        n: int = 3
        tags: list[str] = field(default_factory=list)

        def validate(self):
            if self.gain <= 0:
                raise ValueError(f"gain must be > 0, got {self.gain}")


@pytest.fixture
def toy():
    registry.register("controller", "toy_ctrl", Toy)
    yield
    registry.unregister("controller", "toy_ctrl")


def test_builtin_kinds_have_plugins():
    for kind, name in [("backend", "sim"), ("features", "pca"), ("estimator", "r1"),
                       ("controller", "mpc"), ("task", "deform")]:
        assert name in registry.available(kind)


def test_register_and_create(toy):
    obj = registry.create("controller", "toy_ctrl", gain=2.0, n=4)
    assert isinstance(obj, Toy)
    assert obj.cfg.gain == 2.0 and obj.cfg.n == 4 and obj.cfg.tags == []
    assert obj.plugin_name == "toy_ctrl"
    assert "toy_ctrl" in registry.available("controller")


def test_register_as_decorator():
    @registry.register("estimator", "toy_est")
    class E(Plugin):
        pass

    try:
        assert registry.get_class("estimator", "toy_est") is E
        with pytest.raises(registry.RegistryError, match="already registered"):
            registry.register("estimator", "toy_est", E)
    finally:
        registry.unregister("estimator", "toy_est")


def test_unknown_name_lists_registered_and_suggests():
    with pytest.raises(registry.RegistryError) as err:
        registry.create("estimator", "bfsg")
    msg = str(err.value)
    assert "unknown estimator plugin 'bfsg'" in msg
    assert "r1" in msg and "Did you mean 'bfgs'?" in msg


def test_unknown_kind():
    with pytest.raises(registry.RegistryError, match="Did you mean 'estimator'"):
        registry.available("estimater")


def test_unknown_param_names_key_and_allowed(toy):
    with pytest.raises(registry.PluginConfigError) as err:
        registry.create("controller", "toy_ctrl", gian=1.0)
    msg = str(err.value)
    assert "'gian'" in msg and "did you mean 'gain'" in msg and "allowed: gain, n, tags" in msg


def test_wrong_type_names_key(toy):
    with pytest.raises(registry.PluginConfigError) as err:
        registry.create("controller", "toy_ctrl", n="three")
    assert "'n'" in str(err.value) and "int" in str(err.value)


def test_validate_hook(toy):
    with pytest.raises(registry.PluginConfigError, match="gain must be > 0, got -1.0"):
        registry.create("controller", "toy_ctrl", gain=-1.0)


def test_broken_entry_point_reports_target():
    registry.register("controller", "broken", "rodexp.no_such_module:Thing")
    try:
        with pytest.raises(registry.RegistryError, match="could not be loaded from"):
            registry.create("controller", "broken")
    finally:
        registry.unregister("controller", "broken")


def test_listing_imports_no_implementation():
    import subprocess
    import sys

    code = (
        "import sys; from rodexp import registry; registry.describe(); "
        "bad=[m for m in ('torch','mlflow','sklearn','cv2') if m in sys.modules]; print(bad)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_every_builtin_plugin_loads_and_has_schema():
    for kind in registry.KINDS:
        for name in registry.available(kind):
            spec = registry.get_spec(kind, name)
            if not spec.source.startswith("entry-point:rodexp"):
                continue
            cls = spec.load()
            schema = registry.config_schema(kind, name)
            assert schema is not None, f"{kind}/{name} has no Config dataclass"
            registry.create(kind, name)  # defaults are valid
            assert cls is not None
