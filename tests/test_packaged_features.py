"""The fits that ship with rodexp (``plugins/features/packaged``, issue 17: a first default job
that does not spend half a minute fitting the DAE): sealed and named by their cache key, taken
by the first default job, refused when damaged, and still what today's code would fit."""

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from omegaconf import OmegaConf

from rodexp import cli, registry
from rodexp.data import plain_cfg
from rodexp.plugins.features.dae import DAEFeatures
from rodexp.plugins.features.serialization import load_features
from rodexp.plugins.tasks import artifacts, common
from rodexp.plugins.tasks.common import (
    FINGERPRINT_EVERY,
    FINGERPRINT_FILE,
    FINGERPRINT_HEAD,
    FINGERPRINT_HEAD_EVERY,
    PACKAGED_DIR,
    FitSettings,
    fingerprint_mismatch,
    fitted_features,
    package_fit,
    packaged_entry,
    reconstruction_rms,
)

REFRESH = "run `.venv/bin/python scripts/package_features` and commit what it writes"


def _compose(overrides=()):
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=cli.conf_dir(), version_base="1.3"):
        cfg = compose(config_name="config", overrides=list(overrides))
    GlobalHydra.instance().clear()
    return cfg


def _fit_of(cfg, **changes):
    return FitSettings(**{**OmegaConf.to_container(cfg.task.fit, resolve=True), **changes})


class _Ctx:
    """What :func:`fitted_features` reads of a run's context, without an MLflow run."""

    def __init__(self, cfg, root: Path):
        self.cfg, self.output_root, self.cache_dir = cfg, root, root / "cache"

    def create(self, group):
        return registry.create_from_config(group, plain_cfg(self.cfg[group]))


@pytest.fixture
def isolated(monkeypatch, tmp_path):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "sqlite:///" + str(tmp_path / "mlflow.db"))
    return tmp_path


def _entries(root: Path) -> list[Path]:
    return [p for p in (root / "cache" / "features").iterdir() if not p.name.startswith(".")]


def test_packaged_fits_are_sealed_named_by_their_key_and_reproduce_their_fingerprint():
    folders = [p for p in PACKAGED_DIR.iterdir() if p.is_dir() and not p.name.startswith(".")]
    assert folders, f"no packaged fit in {PACKAGED_DIR}"
    for folder in folders:
        artifacts.verify(folder, "packaged features")
        meta = json.loads((folder / "meta.json").read_text())
        assert meta["key"] == folder.name and meta["dataset"] is None
        model = load_features(folder / meta["model_file"])
        with np.load(folder / FINGERPRINT_FILE) as z:
            C, rms, C_head = z["C"], float(z["rms"]), z["C_head"]
        assert C.shape[0] == -(-meta["n"] // FINGERPRINT_EVERY)
        assert C_head.shape == (-(-min(meta["n"], FINGERPRINT_HEAD) // FINGERPRINT_HEAD_EVERY),
                                *C.shape[1:])
        # the fitting shapes both hold (0, 100, 200) are the same ones
        both = FINGERPRINT_EVERY // FINGERPRINT_HEAD_EVERY
        n_both = -(-len(C_head) // both)
        assert fingerprint_mismatch(C_head[::both], C[:n_both]) is None
        # the inference code of today gives the reconstruction the fit was packaged with
        assert reconstruction_rms(model, C) == pytest.approx(rms, rel=1e-6), REFRESH


def test_the_default_config_has_a_packaged_fit():
    cfg = _compose()
    key = common._cache_key(cfg, _fit_of(cfg))
    assert packaged_entry(key) is not None, (
        f"the default config's features cache key is {key}, and rodexp ships no fit for it "
        f"(a default of the features, the sim or task.fit changed): {REFRESH}")


def test_the_default_fitting_shapes_are_still_the_packaged_ones():
    """The cache key holds the configs, not the code: record the default fit's shapes again
    with today's rod and random motion, and compare with the packaged fingerprint. Fails
    when a change of the code would make a fit made here differ from the packaged one."""
    cfg = _compose()
    fit = _fit_of(cfg)
    folder = packaged_entry(common._cache_key(cfg, fit))
    assert folder is not None, REFRESH
    C = common._random_motion_library(SimpleNamespace(cfg=cfg), fit)["C"]
    with np.load(folder / FINGERPRINT_FILE) as z:
        C_packaged, C_head = z["C"], z["C_head"]
    why = fingerprint_mismatch(C[::FINGERPRINT_EVERY], C_packaged)
    assert why is None, f"{why}: {REFRESH}"
    # what a first job checks: the head of the motion
    why = fingerprint_mismatch(C[:FINGERPRINT_HEAD:FINGERPRINT_HEAD_EVERY], C_head)
    assert why is None, f"{why}: {REFRESH}"


def _shapes(n=30, seed=0):
    """n smooth shapes (n, 100, 2) with their ends at fixed random positions."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, 100)[None, :, None]
    a, b = rng.normal(size=(n, 1, 2)), rng.normal(size=(n, 1, 2))
    bump = rng.normal(size=(n, 1, 2)) * np.sin(np.pi * s)
    return a + (b - a) * s + 0.3 * bump


def test_the_fingerprint_rule_takes_other_branches_and_refuses_a_changed_rod_or_motion():
    """Shapes on other branches of the rod's equilibria (another machine's rounding) are
    allowed, up to 1 - FINGERPRINT_MIN_SAME of them; a change of every shape (the rod), of
    the grippers' positions (the random motion) or of the count is refused."""
    C_fp = _shapes()
    n = len(C_fp)
    assert fingerprint_mismatch(C_fp.copy(), C_fp) is None
    assert fingerprint_mismatch(C_fp + 0.5 * common.FINGERPRINT_TOL, C_fp) is None
    # rounding on another machine: the largest allowed share of shapes on other branches
    k = n - int(np.ceil(common.FINGERPRINT_MIN_SAME * n))
    flipped = C_fp.copy()
    flipped[:k, 1:-1] *= -1.0  # the middle on another branch, the ends kept
    assert fingerprint_mismatch(flipped, C_fp) is None
    flipped[k, 1:-1] *= -1.0  # one more: too few shapes are the same
    assert "the rod changed" in fingerprint_mismatch(flipped, C_fp)
    # a change of the physics moves every shape a little
    bent = C_fp.copy()
    bent[:, 1:-1] += 1e-6
    assert "only 0 of its 30" in fingerprint_mismatch(bent, C_fp)
    # a change of the random motion moves the grippers
    moved = C_fp.copy()
    moved[7, -1] += 1e-5
    assert "random motion changed" in fingerprint_mismatch(moved, C_fp)
    assert "random motion changed" in fingerprint_mismatch(np.full_like(C_fp, np.nan), C_fp)
    assert "in the fingerprint" in fingerprint_mismatch(C_fp[:-1], C_fp)


def test_the_first_default_job_takes_the_packaged_fit_then_the_cache(isolated, monkeypatch):
    cfg = _compose()
    fit = _fit_of(cfg)
    ctx = _Ctx(cfg, isolated / "outputs")
    recorded = []
    record = common._random_motion_library

    def counted(ctx_, fit_, n=None):
        recorded.append(n)
        return record(ctx_, fit_, n)

    monkeypatch.setattr(common, "_random_motion_library", counted)
    f1, info1 = fitted_features(ctx, fit)
    assert info1["features_source"] == "packaged"
    assert recorded == [FINGERPRINT_HEAD]  # only the head of the motion, for the check
    (entry,) = _entries(ctx.output_root)
    artifacts.verify(entry)  # sealed like a fit made here
    src = packaged_entry(info1["key"])
    meta = json.loads((src / "meta.json").read_text())
    assert (entry / meta["model_file"]).read_bytes() == (src / meta["model_file"]).read_bytes()
    assert not (entry / FINGERPRINT_FILE).exists()
    assert not (entry / common.LIBRARY_FILE).exists()
    # the planner's library is recorded when a planner first needs it, in a folder of its
    # own, sealed; then read from there
    lib = common.shape_library(ctx, fit, f1, np.full(2, 0.01))
    assert recorded == [FINGERPRINT_HEAD, None] and len(lib.C) == meta["n"]
    folder = ctx.cache_dir / "library" / common._library_key(cfg, fit)
    artifacts.verify(folder, "library")
    with np.load(src / FINGERPRINT_FILE) as fp:
        assert fingerprint_mismatch(lib.C[::FINGERPRINT_EVERY], fp["C"]) is None
    again = common.shape_library(_Ctx(cfg, ctx.output_root), fit, f1, np.full(2, 0.01))
    assert recorded == [FINGERPRINT_HEAD, None]
    np.testing.assert_array_equal(again.C, lib.C)
    np.testing.assert_array_equal(again.R, lib.R)
    f2, info2 = fitted_features(_Ctx(cfg, ctx.output_root), fit)
    assert info2["features_source"] == "cache" and info2["key"] == info1["key"]
    with np.load(src / FINGERPRINT_FILE) as z:
        C = z["C"].reshape(len(z["C"]), -1)
    np.testing.assert_array_equal(f2.encode(C), f1.encode(C))


CHEAP = ["features=pca", "task.fit.samples=150"]


def test_package_fit_round_trip_and_packaged_false(isolated, monkeypatch):
    """What scripts/package_features does, on a cheap fit: the packaged folder is taken by a
    new output folder's first job, and ``task.fit.packaged=false`` fits instead."""
    cfg = _compose(CHEAP)
    fit = _fit_of(cfg, packaged=False)
    first = _Ctx(cfg, isolated / "a")
    f0, info0 = fitted_features(first, fit)
    assert info0["features_source"] == "fitted"
    root = isolated / "packaged"
    folder = package_fit(_entries(first.output_root)[0], root)
    assert folder == root / info0["key"]
    artifacts.verify(folder)
    monkeypatch.setattr(common, "PACKAGED_DIR", root)

    f1, info1 = fitted_features(_Ctx(cfg, isolated / "b"), _fit_of(cfg))
    assert info1["features_source"] == "packaged" and info1["key"] == info0["key"]
    with np.load(folder / FINGERPRINT_FILE) as z:
        C = z["C"]
        assert float(z["rms"]) == pytest.approx(reconstruction_rms(f0, C), rel=1e-12)
        with np.load(_entries(first.output_root)[0] / common.LIBRARY_FILE) as lib:
            np.testing.assert_array_equal(z["C_head"], lib["C"][:FINGERPRINT_HEAD:
                                                                FINGERPRINT_HEAD_EVERY])
    np.testing.assert_array_equal(f1.encode(C.reshape(len(C), -1)),
                                  f0.encode(C.reshape(len(C), -1)))
    _, info2 = fitted_features(_Ctx(cfg, isolated / "c"), fit)  # packaged=false: fits here
    assert info2["features_source"] == "fitted"
    with pytest.raises(ValueError, match="installed from a packaged fit"):
        package_fit(_entries(isolated / "b")[0], isolated / "again")
    meta = json.loads((folder / "meta.json").read_text())
    assert meta["platform"] == common.fit_platform() and "cpu=" in meta["platform"]


def test_package_fit_refuses_an_entry_without_its_fitting_shapes(isolated):
    cfg = _compose(CHEAP)
    ctx = _Ctx(cfg, isolated / "a")
    fitted_features(ctx, _fit_of(cfg, packaged=False))
    (entry,) = _entries(ctx.output_root)
    (entry / common.LIBRARY_FILE).unlink()
    with pytest.raises(ValueError, match="library.npz"):
        package_fit(entry, isolated / "packaged")


def _packaged_copy(tmp_path, monkeypatch):
    """A copy of the default packaged fit in a folder of its own, used as PACKAGED_DIR."""
    cfg = _compose()
    fit = _fit_of(cfg)
    key = common._cache_key(cfg, fit)
    root = tmp_path / "packaged"
    shutil.copytree(packaged_entry(key), root / key)
    monkeypatch.setattr(common, "PACKAGED_DIR", root)
    return cfg, fit, key, root / key


def test_a_damaged_packaged_fit_is_not_used(isolated, monkeypatch, capsys):
    cfg, fit, key, folder = _packaged_copy(isolated, monkeypatch)
    model = folder / "model.npz"
    data = bytearray(model.read_bytes())
    data[len(data) // 2] ^= 0xFF
    model.write_bytes(bytes(data))
    cache = isolated / "outputs" / "cache" / "features" / key
    features, _ = common._install_packaged(SimpleNamespace(cfg=cfg), fit, key, cache, DAEFeatures)
    assert features is None
    err = capsys.readouterr().err
    assert "warning" in err and "model.npz changed" in err and "fitting" in err
    assert not cache.exists()


@pytest.mark.parametrize("head", [True, False], ids=["head", "older-fingerprint"])
def test_a_packaged_fit_of_other_shapes_is_not_used(isolated, monkeypatch, capsys, head):
    """A packaged fit whose fingerprint no longer matches the shapes today's code records
    (here: moved by 1 mm, the manifest sealed again) is refused. The head of the motion is
    what is checked; a fingerprint without one (older) is checked on the whole motion, whose
    shapes are then handed back for the fit."""
    cfg, fit, key, folder = _packaged_copy(isolated, monkeypatch)
    with np.load(folder / FINGERPRINT_FILE) as z:
        arrays = {"C": z["C"] + 1e-3, "rms": z["rms"]}
        if head:
            arrays["C_head"] = z["C_head"] + 1e-3
    np.savez(folder / FINGERPRINT_FILE, **arrays)
    artifacts.write_checked(folder)
    cache = isolated / "outputs" / "cache" / "features" / key
    features, library = common._install_packaged(SimpleNamespace(cfg=cfg), fit, key, cache,
                                                 DAEFeatures)
    assert features is None
    assert library is None if head else len(library["C"]) == fit.samples
    err = capsys.readouterr().err
    assert "differ by 0.001" in err and "scripts/package_features" in err
    assert not cache.exists()


def test_an_older_packaged_fingerprint_is_checked_on_the_whole_motion(isolated, monkeypatch):
    """Without ``C_head`` the whole motion is recorded, checked against ``C`` and kept in the
    cache entry as the planner's library (what every first job did before the head)."""
    cfg, fit, key, folder = _packaged_copy(isolated, monkeypatch)
    with np.load(folder / FINGERPRINT_FILE) as z:
        np.savez(folder / FINGERPRINT_FILE, C=z["C"], rms=z["rms"])
    artifacts.write_checked(folder)
    cache = isolated / "outputs" / "cache" / "features" / key
    features, library = common._install_packaged(SimpleNamespace(cfg=cfg), fit, key, cache,
                                                 DAEFeatures)
    assert features is not None and len(library["C"]) == fit.samples
    with np.load(cache / common.LIBRARY_FILE) as z:
        np.testing.assert_array_equal(z["C"], library["C"])


def test_a_stray_cache_folder_is_discarded_not_a_crash(isolated, capsys):
    """A folder at the entry's place without meta.json (left by something else) is moved
    away with a warning and the features are fitted (it used to stop the job)."""
    cfg = _compose(CHEAP)
    fit = _fit_of(cfg, packaged=False)
    key = common._cache_key(cfg, fit)
    stray = isolated / "outputs" / "cache" / "features" / key
    stray.mkdir(parents=True)
    (stray / "notes.txt").write_text("x")
    _, info = fitted_features(_Ctx(cfg, isolated / "outputs"), fit)
    assert info["features_source"] == "fitted"
    assert "no SHA256SUMS" in capsys.readouterr().err
    artifacts.verify(stray)  # the entry there now is the fit


@pytest.mark.slow
def test_a_default_fit_made_here_matches_the_packaged_one(isolated):
    """The whole default fit with today's code (``task.fit.packaged=false``). On the platform
    it was packaged on (meta.json's ``platform``) it is the packaged fit to 1e-9; elsewhere
    another BLAS kernel or CPU changes the last digits, the 4000 training steps drift (other
    seeds give 0.87-0.94 of its reconstruction RMS), so it must only be about as good:
    at most 1.3x the packaged RMS on the fingerprint shapes."""
    cfg = _compose()
    f, info = fitted_features(_Ctx(cfg, isolated / "outputs"), _fit_of(cfg, packaged=False))
    assert info["features_source"] == "fitted"
    folder = packaged_entry(info["key"])
    assert folder is not None, REFRESH
    with np.load(folder / FINGERPRINT_FILE) as z:
        C, rms = z["C"], float(z["rms"])
    here = reconstruction_rms(f, C)
    meta = json.loads((folder / "meta.json").read_text())
    if meta.get("platform") == common.fit_platform():
        assert here == pytest.approx(rms, rel=1e-9), REFRESH
    else:
        assert here <= 1.3 * rms, REFRESH
