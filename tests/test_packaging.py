"""Packaging: plugins/ and conf/ ship inside the wheel as rodexp.plugins and rodexp.conf."""

import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_every_plugin_package_is_listed_in_pyproject():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "packages"
    ])
    found = {"rodexp", "rodexp.conf"}
    for init in (ROOT / "plugins").rglob("__init__.py"):
        rel = init.parent.relative_to(ROOT / "plugins").parts
        found.add(".".join(("rodexp", "plugins", *rel)))
    missing = found - listed
    assert not missing, f"add to [tool.setuptools] packages in pyproject.toml: {sorted(missing)}"


@pytest.mark.slow
def test_wheel_contains_configs_and_runs_from_any_directory(tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(tmp_path),
         str(ROOT)],
        check=True,
    )
    wheel = next(tmp_path.glob("rodexp-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "rodexp/conf/config.yaml" in names
    assert "rodexp/conf/task/deform.yaml" in names
    packaged = [n for n in names if n.startswith("rodexp/plugins/features/packaged/")]
    for f in ("model.npz", "meta.json", "fingerprint.npz", "SHA256SUMS"):  # the default fit
        assert any(n.endswith("/" + f) for n in packaged), (f, packaged)
    assert any(n.startswith("rodexp/plugins/backends/sim/") for n in names)
    assert not any(n.startswith(("plugins/", "conf/")) for n in names), "top-level package"
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    code = (
        "import rodexp, rodexp.cli as c; from rodexp import registry;"
        "print(rodexp.__file__); print(c.conf_dir()); print(registry.available('task'))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=elsewhere, capture_output=True, text=True, check=True,
        env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"},
    ).stdout.splitlines()
    assert out[0].startswith(str(site)) and out[1].startswith(str(site))
    assert "deform" in out[2]
    listing = subprocess.run(
        [sys.executable, "-m", "rodexp", "--list", "task"], cwd=elsewhere, capture_output=True,
        text=True, check=True, env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"},
    ).stdout
    assert "deform" in listing
