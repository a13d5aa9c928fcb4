"""Every config in conf/ composes, and every selected plugin instantiates from it."""

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from rodexp import cli, registry

CONF = Path(cli.conf_dir())
GROUPS = ["task", "backend", "centerline", "features", "estimator", "controller"]


def _options(group):
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def _compose(overrides):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=overrides, return_hydra_config=False)


def test_conf_dir_is_packaged():
    assert (CONF / "config.yaml").exists()


def test_default_config_composes_and_validates():
    cfg = _compose([])
    assert cfg.task.name == "deform" and cfg.backend.name == "sim"
    assert cfg.features.name == "dae" and cfg.estimator.name == "r1"
    assert cfg.controller.name == "mpc"
    validated = cli.validate(cfg)
    assert set(validated) >= {"task", "backend", "features", "estimator", "controller"}


@pytest.mark.parametrize(
    "group,option", [(g, o) for g in GROUPS for o in _options(g)]
)
def test_every_group_option_composes_and_instantiates(group, option):
    cfg = _compose([f"{group}={option}"])
    node = cfg[group]
    assert node.name == option, f"conf/{group}/{option}.yaml must say name: {option}"
    assert option in registry.available(group)
    cli.validate(cfg)
    registry.create_from_config(group, node)


def test_every_registered_builtin_has_a_yaml():
    for group in GROUPS:
        for name in registry.available(group):
            if registry.get_spec(group, name).source == "entry-point:rodexp":
                assert (CONF / group / f"{name}.yaml").exists(), f"conf/{group}/{name}.yaml"


@pytest.mark.parametrize("planner", registry.available("planner"))
def test_every_planner_composes_from_its_schema(planner):
    """Planners have no YAML file: their config node is their Config dataclass."""
    cfg = _compose([f"planner={planner}"])
    assert cfg.planner.name == planner
    cli.validate(cfg)
    registry.create_from_config("planner", cfg.planner)


def test_default_planner_is_the_papers_local_servo():
    assert _compose([]).planner.name == "none"


def test_yaml_keys_match_schema():
    """A YAML file may not carry keys its plugin's schema does not know (nor miss none)."""
    import dataclasses

    for group in GROUPS:
        for option in _options(group):
            cfg = _compose([f"{group}={option}"])
            keys = set(cfg[group].keys()) - {"name"}
            schema = registry.config_schema(group, option)
            fields = {f.name for f in dataclasses.fields(schema)} if schema else set()
            assert keys == fields, f"conf/{group}/{option}.yaml: {keys ^ fields}"


def _same(a, b) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) or isinstance(b, float):
        return a == pytest.approx(b, rel=1e-6)
    return a == b


def test_yaml_values_are_the_schema_defaults():
    """What a plugin's YAML composes to is its dataclass's defaults, nested blocks included
    (conf/features/dae.yaml once said cosine while the DAE's default was plateau)."""
    import dataclasses

    from omegaconf import OmegaConf

    for group in GROUPS:
        for option in _options(group):
            schema = registry.config_schema(group, option)
            if schema is None:
                continue
            node = OmegaConf.to_container(_compose([f"{group}={option}"])[group], resolve=True)
            defaults = dataclasses.asdict(schema())
            wrong = {k: (node[k], v) for k, v in defaults.items() if not _same(node[k], v)}
            assert not wrong, f"conf/{group}/{option}.yaml (yaml, dataclass): {wrong}"


@pytest.mark.parametrize("group,option", [(g, o) for g in GROUPS for o in _options(g)])
def test_plugin_yaml_restates_no_default(group, option):
    """The dataclass is the one source of a default: a plugin's YAML starts from its schema
    node (``/schema/<group>/<name>@_here_``, stored from the dataclass) and carries comments
    and nested config groups only, no values."""
    import yaml

    text = (CONF / group / f"{option}.yaml").read_text()
    data = yaml.safe_load(text) or {}
    assert set(data) == {"defaults"}, f"conf/{group}/{option}.yaml sets {set(data) - {'defaults'}}"
    entries = data["defaults"]
    assert entries[0] == f"/schema/{group}/{option}@_here_", entries
    assert "_self_" in entries


def test_nested_group_yaml_restates_no_default():
    """conf/centerline/{mask,route,plausibility}/default.yaml document their dataclass's
    fields (MaskConfig, RouteConfig, PlausibilityConfig, nested in every extractor's schema)
    in comments and set no value."""
    import yaml

    nested = sorted(CONF.glob("*/*/*.yaml"))
    assert nested, "no nested group files found"
    for path in nested:
        if path.parts[-3] in ("hydra", "experiment"):
            continue
        assert not yaml.safe_load(path.read_text()), f"{path} sets values"


def test_schema_nodes_are_the_dataclass_defaults():
    """The stored schema node is the dataclass (name added): what every YAML starts from."""
    import dataclasses

    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    cli.conf_dir()
    repo = ConfigStore.instance().repo
    for group in GROUPS:
        for name in registry.available(group):
            schema = registry.config_schema(group, name)
            node = repo["schema"][group][f"{name}.yaml"].node
            # independent of how the node is made: the dataclass's own instance
            expected = {"name": name, **(dataclasses.asdict(schema()) if schema else {})}
            assert _same(OmegaConf.to_container(node), expected), (group, name)


def test_composing_imports_only_the_selected_plugins():
    """The schema nodes are built when Hydra loads them: composing the default config
    imports the selected plugins' modules and no other (not the elastica backend, not the
    other estimators, not SciPy's optimizer that bench_sim's paper fit uses)."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from hydra import compose, initialize_config_dir\n"
        "from rodexp import cli\n"
        "with initialize_config_dir(config_dir=cli.conf_dir(), version_base='1.3'):\n"
        "    cfg = compose(config_name='config', overrides=['estimator=sr1'])\n"
        "cli.validate(cfg)\n"
        "mods = sorted(m for m in sys.modules if m.startswith('rodexp.plugins.') and\n"
        "              m.count('.') >= 3)\n"
        "print(cfg.estimator.name, 'scipy.optimize' in sys.modules, *mods)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out[:2] == ["sr1", "False"], out
    loaded = set(out[2:])
    assert not any("elastica" in m or "bench" in m or "landscape" in m for m in loaded), loaded
    assert "rodexp.plugins.tasks.deform" in loaded
    assert "rodexp.plugins.tasks.generate" not in loaded


def test_the_config_store_pickles_with_its_lazy_nodes():
    """Hydra's launchers (joblib, Ray, submitit) pickle the ConfigStore with the rest of
    Hydra's global state: the lazy nodes pickle by reference, built or not, and a node
    built after the round trip is the dataclass's."""
    import pickle

    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    cli.conf_dir()
    repo = ConfigStore.instance().repo
    _ = repo["schema"]["estimator"]["r1.yaml"].node  # one built, the others not
    back = pickle.loads(pickle.dumps(repo))
    for name in ("r1", "sr1"):
        node = back["schema"]["estimator"][f"{name}.yaml"].node
        expected = repo["schema"]["estimator"][f"{name}.yaml"].node
        assert OmegaConf.to_container(node) == OmegaConf.to_container(expected)
        assert node.name == name


def test_a_broken_plugin_fails_only_when_selected(capsys):
    """A registered plugin whose module cannot be imported does not break other jobs; chosen,
    it fails validation with the loader's error (and a warning while composing)."""
    registry.register("controller", "broken_ctrl", "rodexp.no_such_module:Thing")
    try:
        cli.conf_dir()  # stores the new name
        cli.validate(_compose([]))
        assert "broken_ctrl" not in capsys.readouterr().err
        cfg = _compose(["controller=broken_ctrl"])
        assert "could not be loaded" in capsys.readouterr().err
        with pytest.raises(registry.RegistryError, match="could not be loaded from"):
            cli.validate(cfg)
    finally:
        registry.unregister("controller", "broken_ctrl")
    cli.conf_dir()  # an unregistered plugin is not selectable any more
    with pytest.raises(Exception, match="broken_ctrl"):
        _compose(["controller=broken_ctrl"])


@pytest.mark.parametrize("experiment", sorted(p.stem for p in (CONF / "experiment").glob("*.yaml")))
def test_experiment_presets_compose(experiment):
    cfg = _compose([f"+experiment={experiment}"])
    cli.validate(cfg)


def test_unknown_key_fails_before_running():
    cfg = _compose(["+estimator.stpe=0.5"])
    with pytest.raises(registry.PluginConfigError, match="'stpe'"):
        cli.validate(cfg)


def test_wrong_type_fails_before_running():
    cfg = _compose(["controller.H=four"])
    with pytest.raises(registry.PluginConfigError, match="'H'"):
        cli.validate(cfg)


def test_unknown_plugin_name_fails_with_suggestion():
    from hydra.errors import MissingConfigException

    with pytest.raises(MissingConfigException, match="bfsg"):
        _compose(["estimator=bfsg"])
