"""Sec. 5.3 target procedure, dataset collection and closed-loop servoing through the ur5
code path (simulated cell: SimulatedArm + sim rod + sim camera behind the real interfaces)."""

import numpy as np
import pytest

from rodexp import loop, registry
from rodexp.data import load_dataset
from rodexp.plugins.backends.ur5 import UR5Backend
from rodexp.plugins.backends.ur5.procedures import collect_dataset, record_target, replay

DELTA = np.array([0.02, 0.02, 0.1, -0.02, 0.02, 0.1])


@pytest.fixture(scope="module")
def extractor():
    return registry.create("centerline", "som", n_points=30)


@pytest.fixture(scope="module")
def cell_and_data(extractor, tmp_path_factory):
    b = UR5Backend()
    out = tmp_path_factory.mktemp("ds")
    ds = collect_dataset(b, 60, np.random.default_rng(1), extractor, out_dir=out,
                         max_step_m=0.005, max_step_rad=0.05)
    yield b, ds, out
    b.close()


def test_collect_dataset_saves_frames_poses_and_centerlines(cell_and_data):
    b, ds, out = cell_and_data
    assert ds["R"].shape == (60, 6) and ds["C"].shape == (60 - ds["n_failed"], 30, 2)
    assert ds["n_failed"] == 0
    for r in ds["R"]:
        assert b.safety.violation(r) is None
    assert len(ds["frame_files"]) == 60 and (out / ds["frame_files"][-1]).is_file()
    C, R, meta = load_dataset(out / "dataset")
    np.testing.assert_allclose(C, ds["C"])
    assert meta["centerline_units"] == "px" and meta["dof_names"][0] == "x0"
    assert (out / "poses.csv").read_text().startswith("x0,y0,theta0")


def test_record_target_returns_to_the_start(cell_and_data, extractor):
    b, _, _ = cell_and_data
    obs0 = b.reset(seed=0)
    tr = record_target(b, obs0.r + DELTA, extractor)
    assert tr.reached
    np.testing.assert_allclose(tr.r_target, obs0.r + DELTA, atol=5e-4)
    np.testing.assert_allclose(b.r, obs0.r, atol=5e-4)
    assert tr.centerline.shape == (30, 2)
    err = np.sqrt(np.mean(np.sum((tr.centerline - _resampled(tr.info["centerline_px_true"], 30))
                                 ** 2, axis=1)))
    assert err < 3.0  # pixels


def _resampled(c, n):
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    t = np.linspace(0, s[-1], n)
    return np.column_stack([np.interp(t, s, c[:, 0]), np.interp(t, s, c[:, 1])])


def test_servo_closed_loop_through_the_ur5_code_path(cell_and_data, extractor, tmp_path):
    b, ds, _ = cell_and_data
    features = registry.create("features", "pca", p=10).fit(ds["C"].reshape(len(ds["C"]), -1))
    obs0 = b.reset(seed=0)
    c_star = record_target(b, obs0.r + DELTA, extractor).centerline
    b.set_record_dir(tmp_path / "rec")
    obs = b.reset(seed=0)
    cfg = loop.ServoConfig(max_steps=100, tol=2.0, max_linear_step_m=0.005,
                           max_angular_step_rad=0.05)
    J0, obs = loop.initial_jacobian(b, features, cfg.jacobian_init, 10, obs, extractor)
    res = loop.servo(b, features, registry.create("estimator", "r1"),
                     registry.create("controller", "pinv"), c_star, cfg, obs, J0,
                     extractor=extractor)
    assert res.converged, (res.reason, res.message, res.final_rms)
    assert res.final_rms <= 2.0
    # every motion went through the arms' speedL, within the speed limits
    for arm in b.sim_arms:
        speeds = np.array([c[1][0] for c in arm.calls if c[0] == "speedL"])
        assert len(speeds) > 12 and np.all(np.abs(speeds[:, :2]) <= 0.01 + 1e-12)
    # and the run can be replayed offline through another extractor
    b.set_record_dir(None)
    other = registry.create("centerline", "kmeans", n_points=30)
    rows = list(replay(tmp_path / "rec", other))
    assert len(rows) == 1 + 12 + res.steps  # reset, 2q exploration moves, servo steps
    assert [e["kind"] for e, _, _ in rows] == ["reset"] + ["apply"] * (12 + res.steps)
    assert sum(c is not None for _, _, c in rows) >= len(rows) - 1
