"""The sim camera: pinhole projection, workspace fit, rendering, markers beyond the ends."""

import cv2
import numpy as np
import pytest

from rodexp.plugins.backends.sim.camera import Camera, CameraConfig


def curve():
    s = np.linspace(0, 1, 100)
    return np.column_stack([0.1 + 0.5 * s, 0.2 + 0.1 * np.sin(2 * np.pi * s)])


def test_known_points_land_at_expected_pixels():
    cam = Camera()
    assert cam.px_per_m == pytest.approx(340.0)
    uv = cam.project([[0.30, 0.15], [0.40, 0.15], [0.30, 0.25]])
    np.testing.assert_allclose(uv[0], [320.0, 240.0], atol=1e-9)
    np.testing.assert_allclose(uv[1], [354.0, 240.0], atol=1e-9)  # +x: right
    np.testing.assert_allclose(uv[2], [320.0, 206.0], atol=1e-9)  # +y: up in the image


@pytest.mark.parametrize("tilt", [0.0, 0.2])
def test_project_unproject_round_trip(tilt):
    cam = Camera(tilt_rad=tilt)
    P = np.random.default_rng(0).uniform([-0.3, -0.5], [0.9, 0.8], size=(50, 2))
    np.testing.assert_allclose(cam.unproject(cam.project(P)), P, atol=1e-12)


def test_default_workspaces_fit_in_the_frame():
    cam = Camera()
    assert cam.fits([-0.05, 0.85, -0.15, 0.8])  # paper_sim
    assert cam.fits([-0.3, 0.9, -0.5, 0.6])  # dual_arm gripper workspace
    assert not cam.fits([-1.0, 1.0, -1.0, 1.0])


def test_render_shape_dtype_and_ground_truth():
    cam = Camera()
    img, info = cam.render(curve())
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    np.testing.assert_allclose(info["centerline_px"], cam.project(curve()))
    # the rod is dark on the light background along the ground-truth centerline
    uv = np.round(info["centerline_px"][5:-5]).astype(int)
    assert np.all(img[uv[:, 1], uv[:, 0]].max(axis=1) < 100)
    assert img[5, 5].min() > 200


def test_markers_are_red_and_not_on_the_rod():
    cam = Camera()
    c = curve()
    img, info = cam.render(c)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    red = ((hsv[..., 0] <= 10) | (hsv[..., 0] >= 170)) & (hsv[..., 1] >= 100)
    n, lab = cv2.connectedComponents(red.astype(np.uint8))
    assert n - 1 == 2
    mk = info["markers_px"]
    for m in mk:
        assert red[int(round(m[1])), int(round(m[0]))]
    # marker k next to end k, beyond it, and no red pixel within the rod's half width
    gt = info["centerline_px"]
    assert np.linalg.norm(mk[0] - gt[0]) < np.linalg.norm(mk[0] - gt[-1])
    vv, uu = np.nonzero(red)
    from rodexp.plugins.centerline.ordering import polyline_distance

    d = polyline_distance(np.column_stack([uu, vv]).astype(float), gt)
    assert d.min() > info["rod_thickness_px"] / 2


def test_ends_give_marker_direction():
    cam = Camera()
    c = curve()
    ends = np.array([[*c[0], np.pi / 2], [*c[-1], 0.0]])
    mk = cam.marker_positions(c, ends)
    assert mk[0][1] < c[0][1] and mk[0][0] == pytest.approx(c[0][0])  # below end 0
    assert mk[1][0] > c[-1][0]  # right of end 1


def test_difficulty_knobs_are_seeded_and_change_the_frame():
    c = curve()
    clean, _ = Camera().render(c)
    cfg = CameraConfig(noise_sigma=10, blur_sigma_px=1.0, gain=0.8, offset=5, clutter=10,
                       occlusion=0.2, light_gradient=0.3)
    a, ia = Camera(cfg).render(c, rng=np.random.default_rng(1))
    b, _ = Camera(cfg).render(c, rng=np.random.default_rng(1))
    d, _ = Camera(cfg).render(c, rng=np.random.default_rng(2))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, d) and not np.array_equal(a, clean)
    assert ia["occluder_px"] is not None


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="occlusion"):
        Camera(occlusion=1.5)
    with pytest.raises(ValueError, match="position_m"):
        Camera(position_m=[0, 0, -1])
