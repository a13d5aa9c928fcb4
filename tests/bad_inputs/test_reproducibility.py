"""REPRODUCIBILITY across machines (issue 19): every run records what it ran on, and
scripts/install rebuilds an environment from a committed constraints file."""

import platform
import subprocess
from importlib import metadata
from pathlib import Path

import numpy as np
from mlflow.tracking import MlflowClient

from rodexp import environment, tracking

ROOT = Path(__file__).resolve().parents[2]


def _pins(path: Path) -> dict[str, str]:
    pins = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, sep, version = line.partition("==")
            assert sep and name and version and "+" not in version, line
            pins[name] = version
    return pins


def test_every_run_records_its_environment(outputs, tmp_path):
    from omegaconf import OmegaConf

    cfg = OmegaConf.create({"task": {"name": "unit"}, "paths": {"output_root": str(outputs)}})
    tr = tracking.start_run(cfg, tmp_path / "run", None)
    tr.terminate("FINISHED")
    client = MlflowClient(tracking.tracking_uri(outputs))
    run = client.get_run(tr.run_id)
    arts = {a.path for a in client.list_artifacts(tr.run_id, "environment")}
    assert {"environment/requirements.txt", "environment/environment.json"} <= arts
    tag = run.data.tags["rodexp.versions"]
    assert f"python={platform.python_version()}" in tag
    assert f"numpy={np.__version__}" in tag and "mlflow=" in tag and "torch=" in tag
    pins = _pins(tmp_path / "run" / "environment" / "requirements.txt")
    assert pins["numpy"] == np.__version__ and "rodexp" not in pins
    assert pins["torch"] == environment.public_version(metadata.version("torch"))


def test_constraints_file_pins_what_scripts_install_installed():
    """scripts/install uses constraints.txt: the environment the tests run in has exactly
    its versions (a fresh clone on another day resolves the same)."""
    pins = _pins(ROOT / "constraints.txt")
    assert pins["torch"] == "2.13.0"
    for name in environment.KEY_PACKAGES:
        if name == "rodexp":
            assert name not in pins
            continue
        assert name in pins, name
        assert environment.public_version(metadata.version(name)) == pins[name], name
    text = (ROOT / "scripts" / "install").read_text()
    assert '-c "$CONSTRAINTS"' in text and 'pip install "${PIP_FLAGS[@]}" "torch==2.13.0"' \
        in text


def test_install_script_arguments():
    out = subprocess.run(["bash", str(ROOT / "scripts" / "install"), "--help"],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 0 and "--constraints FILE" in out.stdout
    assert "--refresh-constraints" in out.stdout
    bad = subprocess.run(["bash", str(ROOT / "scripts" / "install"), "--frobnicate"],
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "unknown argument --frobnicate" in bad.stderr


def test_requirements_text_is_a_constraints_file():
    text = environment.requirements_text({"torch": "2.13.0+cpu", "numpy": "2.4.6",
                                          "rodexp": "0.1.0"})
    assert text == "torch==2.13.0\nnumpy==2.4.6\n"
    tag = environment.versions_tag({"numpy": "2.4.6", "torch": "2.13.0+cpu"},
                                   [{"user_api": "blas", "internal_api": "openblas",
                                     "version": "0.3.30", "architecture": "Haswell"}])
    assert tag.endswith("numpy=2.4.6 torch=2.13.0+cpu blas=openblas-0.3.30-Haswell")


def test_installed_packages_from_folder_names_are_the_metadata_files():
    """``installed()`` reads names and versions from the metadata folders' names; they are
    what each distribution's own metadata file says (first found on the path wins)."""
    expected: dict[str, str] = {}
    for dist in metadata.distributions():
        name = dist.metadata.get("Name")
        if name and environment._canonical(name) not in expected:
            expected[environment._canonical(name)] = dist.version
    got = environment.installed()
    assert got == dict(sorted(expected.items()))
    assert {"numpy", "mlflow", "hydra-core", "rodexp"} <= set(got)


def test_unusual_metadata_folders_give_what_their_metadata_files_say(tmp_path, monkeypatch):
    """Folders whose names do not carry name and version in the wheel form are read from
    their metadata files: the list is the one importlib.metadata gives for the same path."""
    def dist(folder: str, meta: str, text: str) -> None:
        (tmp_path / folder).mkdir(parents=True)
        (tmp_path / folder / meta).write_text(text)

    dist("legacy_pkg.egg-info", "PKG-INFO", "Metadata-Version: 1.1\nName: Legacy.Pkg\n"
         "Version: 0.3.1\n")
    dist("my-pkg-1.0.dist-info", "METADATA", "Metadata-Version: 2.1\nName: my-pkg\n"
         "Version: 1.0\n")
    dist("Other_Thing-2.0+local.dist-info", "METADATA", "Metadata-Version: 2.1\n"
         "Name: Other_Thing\nVersion: 2.0+local\n")
    dist("eggy-2.0-py3.11.egg/EGG-INFO", "PKG-INFO", "Metadata-Version: 1.1\nName: eggy\n"
         "Version: 2.0\n")
    (tmp_path / "broken-0.1.dist-info").mkdir()  # no METADATA: not a distribution
    (tmp_path / "not-a-dist.txt").write_text("")
    path = [str(tmp_path), str(tmp_path / "eggy-2.0-py3.11.egg"), str(tmp_path / "missing")]
    monkeypatch.setattr("sys.path", path)
    expected: dict[str, str] = {}
    for d in metadata.distributions(path=path):
        try:
            name = d.metadata.get("Name")
        except Exception:  # noqa: BLE001 - newer importlib_metadata raises for no METADATA
            continue
        if name and environment._canonical(name) not in expected:
            expected[environment._canonical(name)] = d.version
    environment.installed.cache_clear()
    try:
        got = environment.installed()
    finally:
        environment.installed.cache_clear()
    assert got == dict(sorted(expected.items()))
    assert got == {"eggy": "2.0", "legacy-pkg": "0.3.1", "my-pkg": "1.0",
                   "other-thing": "2.0+local"}
