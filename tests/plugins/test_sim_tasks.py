"""Tasks ``generate`` and ``bench_sim`` and the dataset format, with a minimal stand-in ctx."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from rodexp import registry
from rodexp.data import (
    FORMAT_VERSION,
    DatasetError,
    load_dataset,
    save_dataset,
)
from rodexp.plugins.backends.sim.paper_fourier import PaperFourierSolver
from rodexp.plugins.backends.sim.rod import RodModel


class FakeCtx:
    """The part of the run context these tasks use."""

    def __init__(self, run_dir: Path, seed: int = 0, **backend):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.seed = seed
        self.backend = backend
        self.metrics: dict = {}
        self.artifacts: list = []

    def create(self, kind):
        assert kind == "backend"
        return registry.create("backend", "sim", **self.backend)

    def log_metric(self, key, value, step=None):
        self.metrics.setdefault(key, []).append((step, value))

    def log_metrics(self, d, step=None):
        for k, v in d.items():
            self.log_metric(k, v, step)

    def log_artifact(self, local_path, artifact_path=None):
        self.artifacts.append(str(local_path))

    def log_dict(self, obj, filename):
        (self.run_dir / filename).write_text(json.dumps(obj, default=str))
        self.artifacts.append(filename)


@pytest.mark.parametrize("mode,layout", [("targets", "paper_sim"), ("walk", "dual_arm")])
def test_generate_writes_a_verified_dataset(tmp_path, mode, layout):
    task = registry.create("task", "generate", n_samples=150, mode=mode, walks=1,
                           progress=False)
    ctx = FakeCtx(tmp_path / "run", seed=7, layout=layout)
    out = task.run(ctx)
    assert out["n_samples"] == 150 and out["generate_s"] > 0
    npz = tmp_path / "run" / "dataset.npz"
    assert str(npz) in ctx.artifacts and str(npz.with_suffix(".json")) in ctx.artifacts
    C, R, meta = load_dataset(npz)
    q = 2 if layout == "paper_sim" else 6
    assert C.shape == (150, 100, 2) and R.shape == (150, q)
    assert meta["format_version"] == FORMAT_VERSION and meta["seed"] == 7
    assert meta["layout"] == layout and meta["rod"]["length_m"] == 0.8
    assert len(meta["sha256"]) == 64
    # the centerlines end at the grippers, consecutive shapes are close (small increments)
    ends = np.load(npz)["ends"]
    np.testing.assert_allclose(C[:, -1], ends[:, 1, :2], atol=1e-8)
    b = ctx.create("backend")
    lim = np.where(b.dof_is_angular, 0.05, 0.01) * (1 if mode == "targets" else 2)
    assert np.all(np.abs(np.diff(R, axis=0)) <= lim + 1e-9)
    # same seed, same data
    ctx2 = FakeCtx(tmp_path / "run2", seed=7, layout=layout)
    registry.create("task", "generate", n_samples=150, mode=mode, walks=1,
                    progress=False).run(ctx2)
    assert load_dataset(tmp_path / "run2" / "dataset.npz")[2]["sha256"] == meta["sha256"]


def test_load_dataset_rejects_corruption_and_versions(tmp_path):
    C = np.random.default_rng(0).normal(size=(5, 10, 2))
    R = np.zeros((5, 2))
    npz, js = save_dataset(tmp_path / "d", C, R, meta={"seed": 1})
    C2, R2, meta = load_dataset(js)  # either path works
    np.testing.assert_array_equal(C2, C)

    np.savez(npz, C=C + 1e-12, R=R)  # modified data, old metadata
    with pytest.raises(DatasetError, match="checksum mismatch"):
        load_dataset(npz)
    assert load_dataset(npz, verify=False)[0].shape == (5, 10, 2)

    save_dataset(tmp_path / "d", C, R)
    m = json.loads(js.read_text())
    m["format_version"] = 99
    js.write_text(json.dumps(m))
    with pytest.raises(DatasetError, match="format_version 99 is not supported"):
        load_dataset(npz)
    m["format_version"] = FORMAT_VERSION
    m["shapes"]["C"] = [5, 11, 2]
    js.write_text(json.dumps(m))
    with pytest.raises(DatasetError, match="shape"):
        load_dataset(npz)
    with pytest.raises(DatasetError, match="not found"):
        load_dataset(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match="C must have shape"):
        save_dataset(tmp_path / "e", np.zeros((3, 4)), R)


def test_paper_fourier_solver_is_close_on_a_smooth_shape():
    ends = ((0.0, 0.0, 0.0), (0.4, 0.4, 0.0))
    ref = RodModel(0.8, 99 * 4 + 1).solve(ends)
    paper = PaperFourierSolver(0.8, 100)
    theta = np.interp(paper.s, (np.arange(ref.theta.size) + 0.5) / ref.theta.size, ref.theta)
    pts = paper.solve(ends, paper.fit_theta(theta))
    np.testing.assert_allclose(pts[0], [0, 0], atol=1e-12)
    np.testing.assert_allclose(pts[-1], [0.4, 0.4], atol=1e-6)
    assert np.max(np.linalg.norm(pts - ref.points[::4], axis=1)) < 0.002


def test_bench_sim_reports_all_metrics(tmp_path):
    task = registry.create(
        "task", "bench_sim", n_steps=25, n_points=[30, 60], paper_steps=4, reference_steps=4,
        reference_factor=2, warmup_steps=2, generate_samples=640, generate_walks=16,
        generate_scalar_samples=100,
    )
    ctx = FakeCtx(tmp_path, seed=3)
    out = task.run(ctx)
    for key in ("solve_ms", "solve_ms_N30", "solve_ms_N60", "solve_ms_N100", "paper_solve_ms",
                "speedup", "paper_shape_error_m", "sim_shape_error_m", "scaling_exponent",
                "generate_s", "generate_cpu_s", "generate_scalar_ms_per_shape",
                "generate_speedup", "load_avg_1min"):
        assert key in out and math.isfinite(out[key]), key
    assert out["solve_ms"] == out["solve_ms_N100"]
    assert out["sim_shape_error_m"] < 1e-3 and out["paper_shape_error_m"] < 5e-3
    assert "bench_sim.json" in ctx.artifacts


@pytest.mark.parametrize("layout,hard", [("paper_sim", 0.23), ("dual_arm", 0.5)])
def test_make_target_without_return_home_gives_the_same_targets(layout, hard):
    """deform's targets (make_target, return_home=False: the rod stays at the target and
    deform resets next) are bit for bit those of the motion that returns home, also when
    draws are rejected for changing the shape too little (a draw after a rejection starts
    where the motion back left the rod, in both)."""
    from rodexp.plugins.tasks.deform import make_target

    b = registry.create("backend", "sim", layout=layout)
    L = b.rod_length_m
    draws = {"n": 0}
    sample = b.sample_r

    def counted(rng):
        draws["n"] += 1
        return sample(rng)

    b.sample_r = counted
    for min_change in (0.03 * L, hard * L):  # the default, and one that rejects draws
        # (hard: about the 40th percentile of a draw's RMS change / L in this layout)
        draws["n"] = 0
        for i in range(4):
            obs0 = b.reset()
            home = make_target(b, np.random.default_rng([7, i]), obs0, min_change)
            np.testing.assert_array_equal(b.state()["r"], obs0.r)  # back at the start
            obs0 = b.reset()
            stay = make_target(b, np.random.default_rng([7, i]), obs0, min_change,
                               return_home=False)
            np.testing.assert_array_equal(np.asarray(b.state()["r"]), stay.r_star)
            np.testing.assert_array_equal(stay.r_star, home.r_star)
            np.testing.assert_array_equal(stay.c_star, home.c_star)
            assert stay.initial_error_rel == home.initial_error_rel
        if min_change == hard * L:
            assert draws["n"] > 2 * 4  # some draws were rejected
