"""Extractor-specific behaviour: thinning spur pruning and loops, SOM tracking and backends,
k-means backends, masks, config checks, and a property test over random masks."""

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rodexp import registry
from rodexp.interfaces import ObservationError
from rodexp.plugins.backends.sim.camera import Camera
from rodexp.plugins.centerline import ordering
from rodexp.plugins.centerline.mask import MaskConfig, prepare
from rodexp.plugins.centerline.thinning import skeleton_graph

EXTRACTORS = registry.available("centerline")


def draw(mask, pts, thickness=5):
    cv2.polylines(mask, [np.round(np.asarray(pts) * 16).astype(np.int32).reshape(-1, 1, 2)],
                  False, 255, thickness, cv2.LINE_8, 4)
    return mask


def arc(n=100):
    s = np.linspace(0, 1, n)
    return np.column_stack([100 + 400 * s, 240 + 80 * np.sin(2 * np.pi * s)])


def test_thinning_prunes_spurs():
    gt = arc()
    m = draw(np.zeros((480, 640), np.uint8), gt)
    for k in (30, 55, 80):  # three side branches, 25 px long
        p = gt[k]
        draw(m, [p, p + [0.0, -25.0]], thickness=3)
    ex = registry.create("centerline", "thinning")
    c = ex.extract(m)
    assert ordering.polyline_distance(c, gt).max() < 2.5
    assert np.linalg.norm(c[0] - gt[0]) < 4 and np.linalg.norm(c[-1] - gt[-1]) < 4


def alpha_curve(n=300):
    """The nodal cubic (t^2 - 1, t (t^2 - 1)): one loop, crossing itself at t = +-1."""
    t = np.linspace(-1.6, 1.6, n)
    return np.column_stack([300 + 80 * (t * t - 1), 240 + 80 * t * (t * t - 1)])


def test_skeleton_graph_counts_loops():
    ring = np.zeros((80, 80), np.uint8)
    cv2.circle(ring, (40, 40), 25, 1, 1)
    _, _, loops, _ = skeleton_graph(ring.astype(bool))
    assert loops == 1
    line = np.zeros((20, 40), bool)
    line[10, 5:35] = True
    line[9, 20] = True  # a one-pixel bump: no spurious 3-cycle
    assert skeleton_graph(line)[2] == 0


@pytest.mark.parametrize("name", EXTRACTORS)
def test_self_crossing_rod_is_reported_not_fatal(name):
    m = draw(np.zeros((480, 640), np.uint8), alpha_curve())
    ex = registry.create("centerline", name)
    c = ex.extract(m)
    assert c.shape == (50, 2) and np.all(np.isfinite(c))
    assert ex.last_info_["self_crossing"] is True and ex.last_info_["loops_found"] >= 1
    assert ex.warnings_ == 1


@pytest.mark.parametrize("name", EXTRACTORS)
def test_rod_touching_the_border(name):
    s = np.linspace(0, 1, 100)
    gt = np.column_stack([-20 + 300 * s, 100 + 60 * s])  # starts outside the frame
    m = draw(np.zeros((240, 320), np.uint8), gt)
    c = registry.create("centerline", name).extract(m)
    assert c[0, 0] < 3  # starts at the border
    inside = gt[gt[:, 0] >= 0]
    assert ordering.polyline_distance(c, inside).mean() < 1.5


def frame(shift_px=0.0):
    s = np.linspace(0, 1, 100)
    c = np.column_stack([0.05 + 0.6 * s, 0.15 + 0.12 * np.sin(2 * np.pi * s)])
    cam = Camera()
    return cam.render(c + [shift_px / cam.px_per_m, 0.0])


def test_som_tracking_warm_start_changes_little():
    img0, _ = frame(0.0)
    img1, info1 = frame(0.5)
    ex = registry.create("centerline", "som", tracking=True)
    c0 = ex.extract(img0)
    assert ex.last_info_["warm_start"] is False
    c1 = ex.extract(img1)
    assert ex.last_info_["warm_start"] is True
    assert np.linalg.norm(c1 - c0, axis=1).mean() < 1.5
    assert ordering.polyline_distance(c1, info1["centerline_px"]).mean() < 1.5
    cold = registry.create("centerline", "som").extract(img1)
    assert np.linalg.norm(c1 - cold, axis=1).mean() < 1.0
    ex.reset()
    ex.extract(img1)
    assert ex.last_info_["warm_start"] is False


def test_som_minisom_backend():
    pytest.importorskip("minisom")
    img, info = frame()
    ex = registry.create("centerline", "som", backend="minisom", minisom_iterations=300)
    c = ex.extract(img)
    assert c.shape == (50, 2)
    assert ordering.polyline_distance(c, info["centerline_px"]).mean() < 1.5


@pytest.mark.parametrize("params", [{"backend": "sklearn"}, {"init": "k-means++"},
                                    {"backend": "sklearn", "minibatch": True}])
def test_kmeans_variants(params):
    img, info = frame()
    c = registry.create("centerline", "kmeans", **params).extract(img)
    assert c.shape == (50, 2)
    assert ordering.polyline_distance(c, info["centerline_px"]).mean() < 1.5


def test_som_line_init():
    img, info = frame()
    c = registry.create("centerline", "som", init="line", iterations=30,
                        sigma_start=8.0).extract(img)
    assert ordering.polyline_distance(c, info["centerline_px"]).mean() < 1.5


def test_markers_roi_and_dark_clutter_rejected():
    s = np.linspace(0, 1, 100)
    c = np.column_stack([0.05 + 0.6 * s, 0.15 + 0.12 * np.sin(2 * np.pi * s)])
    img, info = Camera(clutter=20).render(c, rng=np.random.default_rng(3))
    prep = prepare(img, MaskConfig())
    assert prep.markers is not None
    np.testing.assert_allclose(np.sort(prep.markers[:, 0]), np.sort(info["markers_px"][:, 0]),
                               atol=1.0)
    d = ordering.polyline_distance(prep.pixels, info["centerline_px"])
    assert d.max() < info["rod_thickness_px"]


def test_bright_rod_on_dark_background():
    gt = arc()
    m = draw(np.zeros((480, 640), np.uint8), gt)
    img = np.full((480, 640, 3), 30, np.uint8)
    img[m > 0] = 210
    ex = registry.create("centerline", "som", mask={"rod": "bright"})
    c = ex.extract(img)
    assert ex.last_info_["markers_found"] == 0
    assert ordering.polyline_distance(c, gt).mean() < 1.5


def test_bad_config_fails_with_key_name():
    with pytest.raises(registry.PluginConfigError, match="backend"):
        registry.create("centerline", "som", backend="torch")
    with pytest.raises(registry.PluginConfigError, match="order_from"):
        registry.create("centerline", "kmeans", order_from="point")
    with pytest.raises(registry.PluginConfigError, match="mask.rod"):
        registry.create("centerline", "thinning", mask={"rod": "green"})
    with pytest.raises(registry.PluginConfigError, match="route_max_iter"):
        registry.create("centerline", "kmeans", route_max_iter=0)


def test_kmeans_route_start_runs_at_most_route_max_iter():
    # the route start stops after route_max_iter Lloyd iterations; the other starts keep
    # max_iter; both stay on the rod
    img, info = frame()
    for params, cap in (({"route_max_iter": 2}, 2), ({"init": "spread", "max_iter": 7}, 7)):
        ex = registry.create("centerline", "kmeans", **params)
        c = ex.extract(img)
        assert 1 <= ex.last_info_["kmeans_iter"] <= cap
        assert ordering.polyline_distance(c, info["centerline_px"]).mean() < 1.5
    for backend in ("numpy", "sklearn"):  # scikit-learn's KMeans from the route too
        ex = registry.create("centerline", "kmeans", route_max_iter=1, max_iter=50,
                             backend=backend)
        ex.extract(img)
        assert ex.last_info_["kmeans_iter"] == 1


def test_markers_found_on_the_subsampled_frame_match_the_full_frame():
    # marker_downsample 4 (cv2.resize, nearest pixel) against 1 (the full frame): the
    # centroids agree within the subsampling step, largest first either way
    from rodexp.plugins.centerline.mask import find_markers

    s = np.linspace(0, 1, 100)
    c = np.column_stack([0.05 + 0.6 * s, 0.15 + 0.12 * np.sin(2 * np.pi * s)])
    img, info = Camera().render(c)
    full = find_markers(img, MaskConfig(marker_downsample=1))
    sub = find_markers(img, MaskConfig(marker_downsample=4))
    assert full.shape == sub.shape == (2, 2)
    assert np.abs(full - sub).max() <= 2.0
    ref = np.asarray(info["markers_px"], float)
    for m in sub:
        assert np.linalg.norm(ref - m, axis=1).min() < 2.0


@st.composite
def random_masks(draw_):
    h = draw_(st.integers(20, 120))
    w = draw_(st.integers(20, 160))
    n = draw_(st.integers(1, 6))
    pts = draw_(st.lists(st.tuples(st.floats(-10, w + 10), st.floats(-10, h + 10)),
                         min_size=n, max_size=n))
    thick = draw_(st.integers(1, 9))
    blobs = draw_(st.integers(0, 3))
    seed = draw_(st.integers(0, 2**16))
    m = np.zeros((h, w), np.uint8)
    if len(pts) == 1:
        cv2.circle(m, (int(pts[0][0]), int(pts[0][1])), thick, 255, -1)
    else:
        draw(m, np.array(pts), thickness=thick)
    rng = np.random.default_rng(seed)
    for _ in range(blobs):
        cv2.circle(m, (int(rng.integers(0, w)), int(rng.integers(0, h))),
                   int(rng.integers(1, 5)), 255, -1)
    return m


@pytest.mark.parametrize("name", EXTRACTORS)
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(m=random_masks())
def test_random_masks_give_valid_curve_or_observation_error(name, m):
    ex = registry.create("centerline", name, n_points=20)
    try:
        c = ex.extract(m)
    except ObservationError:
        return
    assert isinstance(c, np.ndarray) and c.shape == (20, 2) and np.all(np.isfinite(c))


@pytest.mark.parametrize("traversal", ["straight", "longest"])
def test_thinning_goes_straight_through_a_crossing(traversal):
    # an alpha-shaped rod: one loop, one crossing, two free ends
    eight = alpha_curve()
    m = draw(np.zeros((480, 640), np.uint8), eight, thickness=7)
    ex = registry.create("centerline", "thinning", traversal=traversal, n_points=100)
    c = ex.extract(m)
    covered = np.mean(ordering.polyline_distance(eight, c) <= 3.0)
    if traversal == "straight":
        assert ex.last_info_["crossings_resolved"] == 1
        assert covered > 0.95
        L = ordering.arc_length(eight)[-1]
        assert abs(ordering.arc_length(c)[-1] - L) < 0.05 * L
    else:
        assert covered < 0.9  # the longest path skips the loop: why "straight" exists
