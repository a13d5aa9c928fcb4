"""Contract suite run over every registered centerline extractor (DESIGN.md):
``extract(image) -> (N, 2)`` float pixels (u, v), ordered end to end, equidistant; the image
is a binary mask (H, W) or a BGR frame (H, W, 3)."""

import numpy as np
import pytest

from rodexp import registry
from rodexp.interfaces import ObservationError
from rodexp.plugins.backends.sim.camera import Camera
from rodexp.plugins.centerline import ordering

EXTRACTORS = registry.available("centerline")


def rod_curve(kind: int) -> np.ndarray:
    """(100, 2) metres: smooth rod shapes of length ~0.8 m inside the camera's view."""
    s = np.linspace(0.0, 1.0, 100)
    if kind == 0:  # S-shape, end 0 at the left
        return np.column_stack([0.6 * s, 0.15 + 0.12 * np.sin(2 * np.pi * s)])
    if kind == 1:  # arch
        return np.column_stack([0.05 + 0.5 * s, 0.1 + 0.3 * np.sin(np.pi * s)])
    # a U opening to the right, end 0 at the top
    t = np.pi * (0.5 + s)
    return np.column_stack([0.3 + 0.2 * np.cos(t), 0.15 + 0.25 * np.sin(t)])


@pytest.fixture(scope="module")
def frames():
    cam = Camera()
    out = []
    for kind in range(3):
        img, info = cam.render(rod_curve(kind))
        out.append((img, info))
    return out


def rod_mask(gt: np.ndarray, shape=(480, 640), thickness=5) -> np.ndarray:
    import cv2

    m = np.zeros(shape, np.uint8)
    cv2.polylines(m, [np.round(gt * 16).astype(np.int32).reshape(-1, 1, 2)], False, 255,
                  thickness, cv2.LINE_8, 4)
    return m


@pytest.fixture(params=EXTRACTORS)
def extractor(request):
    return registry.create("centerline", request.param)


def _check_curve(c: np.ndarray, n: int) -> None:
    assert isinstance(c, np.ndarray) and c.shape == (n, 2)
    assert c.dtype.kind == "f" and np.all(np.isfinite(c))
    assert ordering.spacing_spread(c) < 0.05


@pytest.mark.parametrize("kind", [0, 1, 2])
def test_bgr_frame_shape_equidistant_ordered_accurate(extractor, frames, kind):
    img, info = frames[kind]
    gt = info["centerline_px"]
    c = extractor.extract(img)
    _check_curve(c, extractor.cfg.n_points)
    # default rule: the first marker is the left-most; the curve starts next to it
    m0 = info["markers_px"][np.argmin(info["markers_px"][:, 0])]
    assert np.linalg.norm(c[0] - m0) < np.linalg.norm(c[-1] - m0)
    assert ordering.polyline_distance(c, gt).mean() <= 1.5
    g = gt if np.linalg.norm(gt[0] - m0) < np.linalg.norm(gt[-1] - m0) else gt[::-1]
    g = ordering.resample(g, len(c))
    assert np.linalg.norm(c - g, axis=1).mean() <= 2.0
    assert np.linalg.norm(c[0] - g[0]) <= 4.0 and np.linalg.norm(c[-1] - g[-1]) <= 4.0


@pytest.mark.parametrize("as_bool", [False, True])
def test_mask_input(extractor, frames, as_bool):
    gt = frames[0][1]["centerline_px"]
    m = rod_mask(gt)
    c = extractor.extract(m.astype(bool) if as_bool else m)
    _check_curve(c, extractor.cfg.n_points)
    assert ordering.polyline_distance(c, gt).mean() <= 1.5
    # mask input: no markers, the curve starts at the end with the smaller u
    left = gt[0] if gt[0, 0] < gt[-1, 0] else gt[-1]
    assert np.linalg.norm(c[0] - left) < 5.0


def test_reference_px_overrides_the_rule(extractor, frames):
    img, info = frames[0]
    far_end = info["centerline_px"][-1]
    c = extractor.extract(img, reference_px=far_end)
    assert np.linalg.norm(c[0] - far_end) < 5.0


def test_n_points_is_honoured(frames):
    for name in EXTRACTORS:
        c = registry.create("centerline", name, n_points=30).extract(frames[1][0])
        _check_curve(c, 30)


def test_empty_and_tiny_masks_raise(extractor):
    with pytest.raises(ObservationError, match="0 pixels"):
        extractor.extract(np.zeros((48, 64), np.uint8))
    m = np.zeros((48, 64), np.uint8)
    m[10, 10:13] = 255
    with pytest.raises(ObservationError, match="rod mask has 3 pixels; need at least 20"):
        extractor.extract(m)
    with pytest.raises(ObservationError):
        extractor.extract(np.zeros((4, 4, 4), np.uint8))


def test_second_small_blob_is_ignored(extractor, frames):
    import cv2

    gt = frames[1][1]["centerline_px"]
    m = rod_mask(gt)
    cv2.circle(m, (600, 450), 6, 255, -1)
    c = extractor.extract(m)
    _check_curve(c, extractor.cfg.n_points)
    assert ordering.polyline_distance(c, gt).max() <= 3.0


def test_last_info_has_diagnostics(extractor, frames):
    extractor.extract(frames[0][0])
    info = extractor.last_info_
    for key in ("n_mask_pixels", "ms", "loops_found", "self_crossing", "markers_found"):
        assert key in info
    assert info["markers_found"] == 2 and info["n_mask_pixels"] > 100
