"""What a run ran on: resolved package versions, Python, platform, BLAS kernels.

Results that agree to the last digit on one machine may differ on the next: another BLAS
kernel (OpenBLAS picks one per CPU), or packages resolved on another day. So every run
records its environment (:func:`record`, called by :func:`rodexp.tracking.start_run`):

* ``environment/requirements.txt``: every installed distribution as ``name==version``
  (local version labels such as ``+cpu`` dropped), sorted: a pip *constraints* file, so
  ``scripts/install --constraints requirements.txt`` rebuilds that environment
  (README, "Reproduce an environment");
* ``environment/environment.json``: Python, platform, CPU count, the key versions, the BLAS /
  OpenMP libraries in use with their kernel (``threadpoolctl``), the thread and BLAS
  environment variables, and the rodexp source's git commit when it is a checkout;
* the tag ``rodexp.versions`` (one line: ``python=3.11.2 numpy=2.4.6 torch=2.13.0 ...
  blas=openblas-0.3.29-Haswell``) and ``rodexp.git_commit``, to filter runs in MLflow.

The package list is read once per process, from the metadata folders' names (a few ms).
"""

from __future__ import annotations

import functools
import json
import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

from rodexp.data import json_default

#: the packages whose versions go into the ``rodexp.versions`` tag
KEY_PACKAGES = ("rodexp", "numpy", "scipy", "torch", "scikit-learn", "opencv-python-headless",
                "mlflow", "hydra-core", "omegaconf")
_ENV_PREFIXES = ("OPENBLAS_", "OMP_", "MKL_", "BLIS_", "GOTO", "VECLIB_", "NUMEXPR_")


def _canonical(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


@functools.lru_cache(maxsize=1)
def installed() -> dict[str, str]:
    """Every installed distribution: canonical name -> version (first one found on the path,
    as ``import`` would find it).

    Read from the metadata folders' names (``<name>-<version>.dist-info``, as the wheel
    format names them), one directory listing per path entry. A folder whose name does not
    have that form (no version, an unescaped name, a pip leftover ``~...``, no metadata
    file in it) has its metadata file read, and so do path entries that are not folders
    (zips) or are eggs: the same list as reading every distribution's metadata file, which
    costs about 0.2 s of CPU per job (170 distributions)."""
    out: dict[str, str] = {}

    def add(name: str | None, version: str | None) -> None:
        if name and version and _canonical(name) not in out:
            out[_canonical(name)] = version

    for entry in sys.path:
        base = entry or "."
        try:
            names = None if base.endswith(".egg") else os.listdir(base)
        except OSError:
            names = None
        if names is None:  # a zip, an egg, or nothing: what importlib.metadata finds there
            if os.path.exists(base):
                for dist in metadata.distributions(path=[base]):
                    add(dist.metadata.get("Name"), dist.version)
            continue
        for folder in names:
            if folder.endswith(".dist-info"):
                stem, meta = folder[:-10], "METADATA"
            elif folder.endswith(".egg-info"):
                stem, meta = folder[:-9], "PKG-INFO"
            else:
                continue
            name, _, version = stem.partition("-")
            path = os.path.join(base, folder)
            if meta == "PKG-INFO":
                version = version.split("-py", 1)[0]
            if (name and not name.startswith("~") and version[:1].isdigit()
                    and "-" not in version
                    and (os.path.isfile(os.path.join(path, meta)) or os.path.isfile(path))):
                add(name, version)
                continue
            try:
                dist = metadata.PathDistribution(Path(path))
                add(dist.metadata.get("Name"), dist.version)
            except Exception:  # noqa: BLE001 - an unreadable folder is not a distribution
                continue
    return dict(sorted(out.items()))


def public_version(version: str) -> str:
    """``2.13.0+cpu`` -> ``2.13.0``: a constraint ``==2.13.0`` matches any local build."""
    return version.split("+", 1)[0]


def requirements_text(packages: dict[str, str] | None = None,
                      exclude: tuple[str, ...] = ("rodexp",)) -> str:
    """``name==version`` lines (a pip constraints file) for ``packages`` (default: all
    installed), without ``exclude`` (rodexp itself is installed from its source)."""
    packages = installed() if packages is None else packages
    return "".join(f"{name}=={public_version(v)}\n" for name, v in packages.items()
                   if name not in exclude)


def blas_info() -> list[dict[str, Any]]:
    """The BLAS / OpenMP libraries loaded in this process (threadpoolctl), or []; sorted, so
    that the list does not depend on the order in which the job loaded them."""
    try:
        import numpy  # noqa: F401 - loads the BLAS threadpoolctl reports
        from threadpoolctl import threadpool_info
    except ImportError:  # pragma: no cover - scikit-learn brings threadpoolctl
        return []
    keep = ("user_api", "internal_api", "prefix", "version", "architecture", "num_threads",
            "threading_layer")
    libs = [{k: d.get(k) for k in keep if d.get(k) is not None} for d in threadpool_info()]
    return sorted(libs, key=lambda d: tuple(str(d.get(k, "")) for k in keep))


@functools.lru_cache(maxsize=1)
def git_commit() -> str | None:
    """``git describe --always --dirty`` of the rodexp source, when it is a git checkout."""
    src = Path(__file__).resolve().parent.parent
    if not (src / ".git").exists():
        return None
    try:
        out = subprocess.run(["git", "-C", str(src), "describe", "--always", "--dirty",
                              "--abbrev=12"], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def versions_tag(packages: dict[str, str] | None = None,
                 blas: list[dict[str, Any]] | None = None) -> str:
    """One line with the key versions and the BLAS kernel (the ``rodexp.versions`` tag)."""
    packages = installed() if packages is None else packages
    parts = [f"python={platform.python_version()}"]
    parts += [f"{n}={packages[n]}" for n in KEY_PACKAGES if n in packages]
    for lib in blas_info() if blas is None else blas:
        if lib.get("user_api") == "blas":
            parts.append("blas=" + "-".join(str(lib[k]) for k in
                                            ("internal_api", "version", "architecture")
                                            if lib.get(k)))
    return " ".join(parts)


def record(folder: str | Path) -> tuple[Path, dict[str, str]]:
    """Write ``requirements.txt`` and ``environment.json`` into ``folder``; return the folder
    and the tags (``rodexp.versions``, ``rodexp.git_commit``)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    packages = installed()
    blas = blas_info()
    commit = git_commit()
    (folder / "requirements.txt").write_text(
        "# the environment of this run, as a pip constraints file:\n"
        "#   scripts/install --constraints requirements.txt\n" + requirements_text(packages))
    info = {
        "python": sys.version,
        "implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
        "key_versions": {n: packages[n] for n in KEY_PACKAGES if n in packages},
        "blas": blas,
        "env": {k: v for k, v in sorted(os.environ.items()) if k.startswith(_ENV_PREFIXES)},
        "git_commit": commit,
        "executable": sys.executable,
    }
    (folder / "environment.json").write_text(json.dumps(info, indent=2, default=json_default))
    tags = {"rodexp.versions": versions_tag(packages, blas)[:5000]}
    if commit:
        tags["rodexp.git_commit"] = commit
    return folder, tags
