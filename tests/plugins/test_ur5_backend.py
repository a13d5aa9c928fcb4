"""The ur5 backend without hardware: frames, simulated arms, cells, recording and replay."""

import importlib.util
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from rodexp import registry
from rodexp.interfaces import RodexpError
from rodexp.plugins.backends.ur5 import UR5Backend
from rodexp.plugins.backends.ur5.arms import (
    PlanarFrame,
    ReplayArm,
    ReplayExhausted,
    SimClock,
    SimulatedArm,
)
from rodexp.plugins.backends.ur5.camera_sources import FolderSource, VideoCaptureSource
from rodexp.plugins.backends.ur5.recording import Recorder, ReplayLog

START = np.array([0.0, 0.0, 0.5, 0.6, 0.0, -0.5])


@pytest.fixture
def backend():
    b = UR5Backend()
    b.reset(seed=0)
    yield b
    b.close()


def test_registered_and_importing_it_does_not_import_ur_rtde():
    assert "ur5" in registry.available("backend")
    code = ("import sys; from rodexp import registry; b = registry.create('backend', 'ur5'); "
            "b.reset(); b.close(); "
            "assert not {'rtde_control', 'rtde_receive'} & set(sys.modules), 'imported'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


@pytest.mark.parametrize("seed", range(5))
def test_planar_frame_round_trip(seed):
    rng = np.random.default_rng(seed)
    f = PlanarFrame([*rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi)],
                    theta_offset_rad=rng.uniform(-1, 1))
    xyt = np.array([*rng.uniform(-0.5, 0.5, 2), rng.uniform(-3, 3)])
    pose = f.cell_to_pose(xyt, 0.3)
    back, z = f.pose_to_cell(pose, theta_ref=xyt[2])
    np.testing.assert_allclose(back, xyt, atol=1e-12)
    assert z == pytest.approx(0.3)
    # the tool points down
    M = cv2.Rodrigues(np.array(pose[3:]).reshape(3, 1))[0]
    np.testing.assert_allclose(M[:, 2], [0, 0, -1], atol=1e-12)


def test_angles_are_unwrapped_across_pi():
    f = PlanarFrame([0, 0, 0])
    pose = f.cell_to_pose([0, 0, 3.3], 0.2)  # beyond pi
    th = f.pose_to_cell(pose, theta_ref=3.2)[0][2]
    assert th == pytest.approx(3.3)


def test_simulated_arm_integrates_speed_with_latency_and_stops():
    clock = SimClock()
    f = PlanarFrame([0, 0, 0])
    arm = SimulatedArm(f.cell_to_pose([0.1, 0.2, 0.0], 0.3), clock, latency_s=0.1)
    arm.speedL([0.01, 0.0, 0.0, 0.0, 0.0, 0.1], 0.25, 1.0)
    clock.sleep(0.5)
    p = arm.getActualTCPPose()
    assert p[0] == pytest.approx(0.1 + 0.01 * 0.4)  # moving since t = 0.1 only
    arm.speedStop()
    clock.sleep(1.0)
    p = arm.getActualTCPPose()
    assert p[0] == pytest.approx(0.1 + 0.01 * 0.5)  # stopped 0.1 s after speedStop
    xyt, _ = f.pose_to_cell(p, 0.0)
    assert xyt[2] == pytest.approx(0.05)
    assert not arm.is_moving
    arm.stopScript()
    assert arm.speedL([0.01, 0, 0, 0, 0, 0], 0.25, 1.0) is False  # script ended


def test_latency_and_noise_show_in_the_measured_motion():
    b = UR5Backend(sim={"latency_s": 0.1, "pose_noise_m": 1e-4, "seed": 3})
    try:
        b.reset(seed=0)
        u = np.array([0.004, 0.0, 0.0, 0.0, 0.0, 0.0])
        obs = b.apply(u)
        assert obs.info["u_applied"][0] == pytest.approx(0.004 * 0.8, abs=5e-4)
        assert not np.allclose(obs.info["u_applied"], u, atol=1e-6)
    finally:
        b.close()


def test_reset_is_deterministic_and_rebuilds_the_cell(backend):
    a = backend.reset(seed=0)
    backend.apply(np.full(6, 0.002))
    b = backend.reset(seed=0)
    np.testing.assert_array_equal(a.r, b.r)
    np.testing.assert_array_equal(a.image, b.image)
    np.testing.assert_allclose(b.r, START, atol=1e-12)


def test_image_shows_the_true_centerline(backend):
    obs = backend.apply(np.array([0.003, 0.003, 0.05, -0.003, 0.0, 0.0]))
    uv = np.round(obs.info["centerline_px_true"][10:-10]).astype(int)
    assert np.all(obs.image[uv[:, 1], uv[:, 0]].max(axis=1) < 100)  # the dark rod
    c_m = obs.info["centerline_m_true"]
    np.testing.assert_allclose(c_m[0], obs.r[:2], atol=1e-9)  # end 0 held by gripper 0
    np.testing.assert_allclose(c_m[-1], obs.r[3:5], atol=1e-9)
    assert backend.px_per_m == pytest.approx(340.0)


def test_move_to_reaches_the_target_in_limited_steps(backend):
    target = np.array([0.05, 0.05, 0.6, 0.55, 0.02, -0.4])
    obs = backend.move_to(target)
    assert obs.info["reached"] and obs.info["steps"] == 10  # 0.05 m at 5 mm per period
    np.testing.assert_allclose(obs.r, target, atol=5e-4)
    np.testing.assert_allclose(obs.info["u_applied"], target - START, atol=5e-4)
    obs = backend.move_to(START, max_steps=3)
    assert not obs.info["reached"] and obs.info["steps"] == 3


def test_sample_r_is_inside_the_safety_box(backend):
    rng = np.random.default_rng(0)
    for _ in range(200):
        r = backend.sample_r(rng)
        assert backend.safety.violation(r) is None
        assert np.all(r >= backend.r_low) and np.all(r <= backend.r_high)


def test_real_cell_without_ur_rtde_says_how_to_install():
    if importlib.util.find_spec("rtde_control") is not None:
        pytest.skip("ur_rtde is installed")
    b = UR5Backend(cell="real", arms=[{"ip": "192.0.2.1"}, {"ip": "192.0.2.2"}])
    with pytest.raises(RodexpError, match="ur_rtde"):
        b.reset()
    b.close()


def test_config_is_validated():
    with pytest.raises(registry.PluginConfigError, match="cell"):
        registry.create("backend", "ur5", cell="rea1")
    with pytest.raises(registry.PluginConfigError, match="box"):
        registry.create("backend", "ur5", arms=[{"box": [1, 0, 0, 1, 0, 1]}, {}])
    with pytest.raises(registry.PluginConfigError, match="speedd"):
        registry.create("backend", "ur5", max_linear_speedd_mps=1.0)


def test_hydra_overrides_reach_the_arms():
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from rodexp import cli

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=cli.conf_dir(), version_base="1.3"):
        cfg = compose("config", overrides=["backend=ur5", "backend.cell=real",
                                           "backend.arms.0.ip=10.0.0.5",
                                           "+backend.sim.camera.noise_sigma=3"])
    GlobalHydra.instance().clear()
    b = registry.create_from_config("backend", cfg.backend)
    assert b.cfg.cell == "real" and b.cfg.arms[0].ip == "10.0.0.5"
    assert b.cfg.arms[1].cell_to_base[2] == pytest.approx(math.pi)
    assert b.cfg.sim.camera == {"noise_sigma": 3}


def test_recording_and_replay(tmp_path, backend):
    backend.set_record_dir(tmp_path / "rec")
    us = [np.full(6, 0.001), np.array([0.002, 0, 0.01, 0, -0.002, 0]), np.zeros(6)]
    live = [backend.apply(u) for u in us]
    backend.set_record_dir(None)
    log = ReplayLog(tmp_path / "rec")
    assert [e["kind"] for e in log.entries] == ["apply"] * 3
    assert (tmp_path / "rec" / "meta.json").is_file()
    for (entry, frame), obs, u in zip(log, live, us, strict=True):
        np.testing.assert_allclose(entry["r"], obs.r, atol=1e-12)
        np.testing.assert_allclose(entry["u_commanded"], u)
        np.testing.assert_allclose(entry["u_applied"], obs.info["u_applied"], atol=1e-12)
        np.testing.assert_array_equal(frame, obs.image)  # PNG is lossless
    # the same run replayed through the backend: recorded poses and frames
    rb = UR5Backend(cell="replay", replay_dir=str(tmp_path / "rec"))
    try:
        first = rb.reset()
        np.testing.assert_allclose(first.r, live[0].r, atol=1e-12)
        np.testing.assert_array_equal(first.image, live[0].image)
        nxt = rb.apply(np.zeros(6))
        np.testing.assert_allclose(nxt.r, live[1].r, atol=1e-12)
        rb.apply(np.zeros(6))
        with pytest.raises(ReplayExhausted):
            rb.apply(np.zeros(6))
    finally:
        rb.close()


def test_record_dir_from_config_and_video_frames(tmp_path):
    b = UR5Backend(record_dir=str(tmp_path / "v"), record_frames="video")
    try:
        b.reset(seed=0)
        for _ in range(3):
            b.apply(np.full(6, 0.001))
    finally:
        b.close()
    log = ReplayLog(tmp_path / "v")
    assert len(log.entries) == 4 and (tmp_path / "v" / "frames.mp4").is_file()
    frames = [f for _, f in log]
    assert all(f is not None and f.shape == (480, 640, 3) for f in frames)
    log.close()
    cam = VideoCaptureSource(str(tmp_path / "v" / "frames.mp4"), SimClock())
    assert not cam.threaded and cam.read().image.shape == (480, 640, 3)
    cam.close()


def test_folder_source_and_replay_arm(tmp_path):
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i:03d}.png"), np.full((40, 50, 3), 100 + i, np.uint8))
    src = FolderSource(tmp_path, SimClock())
    vals = [int(src.read().image[0, 0, 0]) for _ in range(3)]
    assert vals == [100, 101, 102] and src.read().image is None
    looped = FolderSource(tmp_path, SimClock(), loop=True)
    assert [int(looped.read().image[0, 0, 0]) for _ in range(4)][-1] == 100
    arm = ReplayArm([[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0]])
    arm.speedL([1, 0, 0, 0, 0, 0])
    assert arm.getActualTCPPose()[0] == 0 and arm.getActualTCPPose()[0] == 1
    with pytest.raises(ReplayExhausted):
        arm.getActualTCPPose()


def test_recorder_rejects_unknown_frame_mode(tmp_path):
    with pytest.raises(ValueError, match="record_frames"):
        Recorder(tmp_path, frames="gif")


def test_real_cell_code_path_with_a_fake_ur_rtde(tmp_path, monkeypatch):
    """cell=real end to end with stand-ins for ur_rtde's two modules (each backed by a
    SimulatedArm on the wall clock) and a folder camera: only the sockets are not real."""
    import types

    from rodexp.plugins.backends.ur5.arms import Clock

    clock = Clock()
    frames = {"10.0.0.1": PlanarFrame([0.45, 0.0, 0.0]),
              "10.0.0.2": PlanarFrame([1.05, 0.0, math.pi])}
    sims = {ip: SimulatedArm(f.cell_to_pose(START[3 * i:3 * i + 3], 0.3), clock)
            for i, (ip, f) in enumerate(frames.items())}
    disconnected = []

    class Control:
        def __init__(self, ip, frequency=-1.0):
            self.arm = sims[ip]
            self.speedL, self.speedStop = self.arm.speedL, self.arm.speedStop
            self.stopScript = self.arm.stopScript

        def disconnect(self):
            disconnected.append("control")

    class Receive:
        def __init__(self, ip, frequency=-1.0):
            self.getActualTCPPose = sims[ip].getActualTCPPose

        def disconnect(self):
            disconnected.append("receive")

    monkeypatch.setitem(sys.modules, "rtde_control",
                        types.SimpleNamespace(RTDEControlInterface=Control))
    monkeypatch.setitem(sys.modules, "rtde_receive",
                        types.SimpleNamespace(RTDEReceiveInterface=Receive))
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i:03d}.png"), np.full((48, 64, 3), 200, np.uint8))
    b = UR5Backend(cell="real", control_period_s=0.05, camera={"source": str(tmp_path)},
                   arms=[{"ip": "10.0.0.1"},
                         {"ip": "10.0.0.2", "cell_to_base": [1.05, 0.0, math.pi],
                          "box": [0.32, 0.9, -0.4, 0.4, -1.7, 0.7]}])
    try:
        obs = b.reset()
        np.testing.assert_allclose(obs.r, START, atol=1e-9)
        u = np.array([0.0004, 0.0, 0.004, 0.0, -0.0004, 0.0])  # at the speed limits
        obs = b.apply(u)
        # measured on the wall clock: the direction exactly, the length within the jitter of
        # a shared machine (a CI run under load measured 0.0037 of the 0.004 rad commanded)
        got = np.asarray(obs.info["u_applied"])
        assert np.all(got[u == 0] == 0.0)
        assert got @ u / (np.linalg.norm(got) * np.linalg.norm(u)) > 0.999
        assert 0.75 < np.linalg.norm(got) / np.linalg.norm(u) < 1.25
        assert obs.image.shape == (48, 64, 3)
        from rodexp.plugins.backends.ur5 import RodLostError

        with pytest.raises(RodLostError, match="no camera frame"):  # the folder ran out
            b.apply(u)
        assert all(not a.is_moving for a in sims.values())
    finally:
        b.close()
    assert all("stopScript" in [c[0] for c in a.calls] for a in sims.values())
    assert sorted(disconnected) == ["control"] * 2 + ["receive"] * 2
