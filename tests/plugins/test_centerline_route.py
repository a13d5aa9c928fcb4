"""The rod's route (plugins/centerline/route.py): through self-crossings by minimal bending,
across gaps within the stated limits, the same path for every extractor, and in the loop
the same parameterisation before and after a loop forms."""

import cv2
import numpy as np
import pytest

from rodexp import registry
from rodexp.interfaces import Observation
from rodexp.loop import centerline_of
from rodexp.plugins.backends.sim.camera import Camera
from rodexp.plugins.centerline import ordering
from rodexp.plugins.centerline.route import (
    CROSSING,
    INTERPOLATED,
    RouteConfig,
    _pair_ports,
    hermite,
    route,
)
from rodexp.plugins.centerline.som import batch_som
from rodexp.plugins.tasks.bench_centerline import cut_mask, real_dir

EXTRACTORS = registry.available("centerline")


def draw(mask, pts, thickness):
    cv2.polylines(mask, [np.round(np.asarray(pts) * 16).astype(np.int32).reshape(-1, 1, 2)],
                  False, 255, thickness, cv2.LINE_8, 4)
    return mask


def alpha(n=400, scale=80.0, c=(300, 240)):
    """The nodal cubic (t^2 - 1, t (t^2 - 1)): one loop, one crossing at t = +-1."""
    t = np.linspace(-1.6, 1.6, n)
    return np.column_stack([c[0] + scale * (t * t - 1), c[1] + scale * t * (t * t - 1)])


def two_loops(n=1000):
    """A cable with two self-crossing loops in a row (a prolate trochoid)."""
    th = np.linspace(0.6 * np.pi, 5.4 * np.pi, n)
    return np.column_stack([30 + 30 * th - 70 * np.sin(th), 240 + 70 * np.cos(th)])


def s_curve(n=300):
    s = np.linspace(0, 1, n)
    return np.column_stack([60 + 500 * s, 240 + 80 * np.sin(2 * np.pi * s)])


def coverage(truth, c, px=3.0):
    return float(np.mean(ordering.polyline_distance(truth, c) <= px))


@pytest.mark.parametrize("thickness", [5, 13])
def test_route_walks_straight_through_a_crossing(thickness):
    gt = alpha(scale=80.0 if thickness < 10 else 110.0, c=(330, 300))
    m = draw(np.zeros((620, 720), np.uint8), gt, thickness)
    rt = route(m > 0)
    assert rt.info["crossings_resolved"] == 1 and rt.info["route_chains"] == 1
    assert coverage(gt, rt.points) > 0.98
    assert np.any(rt.labels == CROSSING) and not np.any(rt.labels == INTERPOLATED)
    # the path crosses itself exactly once, as the rod does
    assert ordering.self_crossings(ordering.resample(rt.points, 200)) == 1
    c = registry.create("centerline", "thinning", n_points=200).extract(m)
    L = ordering.arc_length(gt)[-1]
    assert abs(ordering.arc_length(c)[-1] - L) < 0.03 * L


def test_route_through_two_loops_and_every_extractor_covers_them():
    gt = two_loops()
    m = draw(np.zeros((480, 640), np.uint8), gt, 7)
    rt = route(m > 0)
    assert rt.info["crossings_resolved"] == 2
    assert coverage(gt, rt.points) > 0.98
    for name in EXTRACTORS:
        ex = registry.create("centerline", name, n_points=200)
        c = ex.extract(m)
        assert coverage(gt, c) > 0.97, name
        assert ex.last_info_["crossings_resolved"] == 2 and ex.last_info_["self_crossing"]
        g = gt if np.linalg.norm(c[0] - gt[0]) < np.linalg.norm(c[0] - gt[-1]) else gt[::-1]
        # one ordered path in the rod's own order: point i is near the i-th true point
        assert np.linalg.norm(c - ordering.resample(g, 200), axis=1).mean() < 3.0, name


def test_shallow_crossing_with_a_long_overlap_is_one_crossing():
    # two strands crossing at 15 deg: the masks overlap over several widths
    s = np.linspace(0, 1, 300)
    a = np.column_stack([50 + 500 * s, 240 + 0.27 * 500 * (s - 0.5)])
    loop = np.column_stack([550 + 60 * np.sin(np.pi * s), 240 + 0.27 * 250 + 120 * s])
    b = np.column_stack([550 - 500 * s, 240 + 0.27 * 250 + 120 - 0.27 * 500 * s + 120 * s])
    gt = np.vstack([a, loop, b])
    m = draw(np.zeros((520, 700), np.uint8), gt, 11) > 0
    rt = route(m)
    assert rt.info["route_chains"] == 1
    assert coverage(gt, rt.points) > 0.97


def test_gap_is_bridged_and_marked_interpolated():
    s = np.linspace(0, 1, 300)
    gt = np.column_stack([60 + 500 * s, 240 + 80 * np.sin(2 * np.pi * s)])
    m = draw(np.zeros((480, 640), np.uint8), gt, 7)
    cv2.line(m, (300, 100), (330, 400), 0, 20)  # a cable lying across it
    rt = route(m > 0)
    assert rt.info["gaps_bridged"] == 1 and rt.info["route_chains"] == 1
    assert 15.0 < rt.info["gap_px"][0] < 45.0
    inter = rt.points[rt.labels == INTERPOLATED]
    assert len(inter) > 10 and np.all(np.abs(inter[:, 0] - 315) < 30)
    assert coverage(gt, rt.points) > 0.98  # the bridge follows the hidden part
    ex = registry.create("centerline", "thinning", n_points=100)
    c = ex.extract(m)
    flagged = np.asarray(ex.last_info_["interpolated"])
    assert flagged.shape == (100,) and 2 <= flagged.sum() <= 12
    assert np.all(np.abs(c[flagged, 0] - 315) < 25)


def test_gap_limits_distance_and_alignment():
    s = np.linspace(0, 1, 100)
    m = np.zeros((300, 900), np.uint8)
    draw(m, np.column_stack([50 + 300 * s, 150 + 0 * s]), 7)  # piece A, 300 px
    draw(m, np.column_stack([400 + 300 * s, 150 + 0 * s]), 7)  # B: 50 px gap, in line
    rt = route(m > 0)
    assert rt.info["gaps_bridged"] == 1
    # the same gap with a tighter length limit (50 px > 5 w): not bridged, the longer kept
    rt = route(m > 0, RouteConfig(max_gap_w=5.0))
    assert rt.info["gaps_bridged"] == 0 and rt.info["route_chains"] == 2
    # a piece whose near end points away from A's end (A's tangent 104 deg off the gap
    # chord, more than max_gap_turn_rad): the ends do not line up
    m2 = np.zeros((400, 900), np.uint8)
    draw(m2, np.column_stack([50 + 300 * s, 150 + 0 * s]), 7)
    draw(m2, np.column_stack([330 + 300 * s, 200 + 0 * s]), 7)
    rt = route(m2 > 0)
    assert rt.info["gaps_bridged"] == 0


def hidden_crossing_alpha():
    """(mask, truth, loop part of the truth): the nodal cubic with both loop strands cut
    next to the crossing (a cable lying on them): the tails stay joined through the
    crossing, the loop is a separate piece whose two ends point at one place of the route."""
    t = np.linspace(-1.6, 1.6, 1200)
    gt = alpha(n=1200, scale=200.0, c=(450, 420))
    m = draw(np.zeros((840, 760), np.uint8), gt, 13)
    for t0 in (-0.92, 0.92):
        cv2.circle(m, tuple(np.round(gt[np.argmin(abs(t - t0))]).astype(int)), 15, 0, -1)
    inside = (gt[:, 0] >= 0) & (gt[:, 0] < 760) & (gt[:, 1] >= 0) & (gt[:, 1] < 840)
    return m, gt[inside], gt[np.abs(t) < 0.85]


def test_loop_under_an_occluder_is_spliced_into_the_route():
    m, gt, loop = hidden_crossing_alpha()
    rt = route(m > 0, RouteConfig(splice=False))
    assert rt.info["pieces_spliced"] == 0 and coverage(loop, rt.points) < 0.1
    rt = route(m > 0)
    assert rt.info["pieces_spliced"] == 1 and rt.info["gaps_bridged"] == 2
    # (the truth includes the two hidden stretches and the crossing: about 6 % of it)
    assert coverage(loop, rt.points) > 0.97 and coverage(gt, rt.points) > 0.9
    # the two splice bridges are marked, lie at the hidden crossing, and are counted
    inter = rt.points[rt.labels == INTERPOLATED]
    assert len(inter) > 20 and np.all(np.linalg.norm(inter - [450, 420], axis=1) < 6 * 13)
    assert len(rt.info["gap_px"]) == 2 and max(rt.info["gap_px"]) < 8 * rt.width
    for name in EXTRACTORS:
        ex = registry.create("centerline", name, n_points=200)
        c = ex.extract(m)
        assert ex.last_info_["pieces_spliced"] == 1, name
        assert coverage(loop, c) > 0.9, name


def test_another_cables_loop_is_not_spliced():
    """A second cable bent into a U lying beside the rod, its two ends pointing at the rod
    from 3 w (perpendicular to it), and a straight one alongside: neither is spliced."""
    s = np.linspace(0, 1, 300)
    m = draw(np.zeros((480, 760), np.uint8), np.column_stack([40 + 680 * s, 300 + 0 * s]), 9)
    th = np.linspace(0, np.pi, 300)
    u = np.column_stack([380 + 60 * np.cos(th), 273 - 60 - 60 * np.sin(th)])
    u = np.vstack([[380 + 60, 273], u[0] + [0, -1e-3], u[1:], [380 - 60, 273]])
    draw(m, u, 9)
    draw(m, np.column_stack([200 + 300 * s, 400 + 0 * s]), 9)
    rt = route(m > 0)
    assert rt.info["pieces_spliced"] == 0 and rt.info["gaps_bridged"] == 0
    assert rt.info["route_chains"] == 3
    assert np.all(np.abs(rt.points[:, 1] - 300) < 6)  # the rod only
    # the turn limit is what keeps the U out (a plain bridge's 92 deg would splice it)
    assert route(m > 0, RouteConfig(splice_turn_rad=1.6)).info["pieces_spliced"] == 1
    with pytest.raises(ValueError, match="splice_turn_rad"):
        RouteConfig(splice_turn_rad=0.0).validate()


def test_pairing_and_hermite():
    # four ports of an X crossing: opposite ones pair (cost ~0), not neighbours
    C = np.array([[np.inf, 2.5, 0.01, 2.5], [2.5, np.inf, 2.5, 0.02],
                  [0.01, 2.5, np.inf, 2.5], [2.5, 0.02, 2.5, np.inf]])
    assert sorted(_pair_ports(C, np.full(4, 2.5), 6.0)) == [(0, 2), (1, 3)]
    # a T: the stem stays unpaired
    C3 = np.array([[np.inf, 0.01, 2.4], [0.01, np.inf, 2.4], [2.4, 2.4, np.inf]])
    assert _pair_ports(C3, np.full(3, 2.5), 6.0) == [(0, 1)]
    # pairs above max_cost are never made
    assert _pair_ports(C3, np.full(3, 0.1), 0.001) == []
    p0, p1 = np.array([0.0, 0.0]), np.array([10.0, 0.0])
    H = hermite(p0, np.array([1.0, 0.0]), p1, np.array([1.0, 0.0]))
    assert len(H) == 9 and np.allclose(H[:, 1], 0.0) and np.all(np.diff(H[:, 0]) > 0)


def test_windowed_search_agrees_with_the_full_som():
    # (through a crossing the two differ by design: the windowed search keeps a pixel on
    # its own strand, the full one may hand it to the other strand's node)
    gt = s_curve()
    m = draw(np.zeros((480, 640), np.uint8), gt, 9) > 0
    rt = route(m)
    vv, uu = np.nonzero(m)
    X = np.column_stack([uu, vv]).astype(float)[::3]
    W0 = ordering.resample(rt.points, 120)
    sig = [0.7, 0.6, 0.5]
    full = batch_som(X, W0, sig)
    fast = batch_som(X, W0, sig, window=3)
    assert np.abs(full - fast).max() < 1e-6


def rod_with_loop(a: float, n: int = 300, length_m: float = 0.8) -> np.ndarray:
    """(n, 2) metres: an inextensible rod whose tangent turns by 2 pi a over its middle
    (a >= ~0.8: the middle closes into a loop that crosses the rod)."""
    s = np.linspace(0.0, 1.0, n)
    u = np.clip((s - 0.3) / 0.4, 0.0, 1.0)
    theta = 2.0 * np.pi * a * u * u * (3.0 - 2.0 * u)  # smoothstep
    ds = length_m / (n - 1)
    xy = np.column_stack([np.cumsum(np.cos(theta)), np.cumsum(np.sin(theta))]) * ds
    return xy - xy.mean(axis=0) + [0.3, 0.15]


def test_loop_forming_keeps_ends_and_parameterisation():
    """A rod closing a loop frame by frame, through the loop's centerline_of: every frame
    plausible and within 2 px (mean ordered error) of the truth, end 0 always first (the
    ends never swap), the same parameterisation before and after the loop forms."""
    cam = Camera()
    ex = registry.create("centerline", "som")
    prev = None
    errs, crossed = [], []
    for a in np.linspace(0.0, 1.0, 11):
        img, info = cam.render(rod_with_loop(a))
        obs = Observation(r=np.zeros(2), image=img,
                          info={"reference_px": info["markers_px"][0],
                                "markers_px": info["markers_px"]})
        c = centerline_of(obs, ex, previous=prev)
        g = ordering.resample(info["centerline_px"], len(c))
        errs.append(float(np.linalg.norm(c - g, axis=1).mean()))
        crossed.append(ex.last_info_["self_crossing"])
        prev = c
    assert crossed[0] is False and crossed[-1] is True  # a loop forms on the way
    assert max(errs) < 2.0, errs


def test_ambiguous_crossing_follows_the_previous_frame():
    """A loop closing past 360 deg: at a = 1.15 two pairings of the crossing bend about as
    much and the least-bending one is not the rod's. On its own the frame is read wrong;
    after the frame before it (a = 1.1, unambiguous) the pairing matching it is taken."""
    cam = Camera()
    frames = [cam.render(rod_with_loop(a)) for a in (1.1, 1.15)]

    def info_of(info):
        return {"reference_px": info["markers_px"][0], "markers_px": info["markers_px"]}

    def err(c, info):
        return float(np.linalg.norm(c - ordering.resample(info["centerline_px"], len(c)),
                                    axis=1).mean())

    alone = registry.create("centerline", "thinning")
    c = alone.observe(frames[1][0], info_of(frames[1][1]))
    assert alone.last_info_["ambiguous_crossings"] == 1 and err(c, frames[1][1]) > 8.0
    ex = registry.create("centerline", "thinning")
    prev = ex.observe(frames[0][0], info_of(frames[0][1]))
    assert err(prev, frames[0][1]) < 1.5
    c = ex.observe(frames[1][0], info_of(frames[1][1]), previous=prev)
    assert ex.last_info_["crossing_pairing_from_previous"] is True
    assert err(c, frames[1][1]) < 1.5


@pytest.mark.skipif(real_dir("") is None, reason="shared photographs not available")
@pytest.mark.parametrize("name", ["img57", "img92", "img24"])  # the worst masks
def test_real_masks_with_loops_are_covered(name):
    from skimage.morphology import skeletonize

    m = cv2.imread(str(real_dir("") / "masks" / f"{name}.png"), cv2.IMREAD_GRAYSCALE) > 0
    sk = np.column_stack(np.nonzero(skeletonize(m))[::-1]).astype(float)
    for ex_name in ("thinning", "som"):
        c = registry.create("centerline", ex_name, n_points=200).extract(m)
        assert coverage(sk, c) >= 0.95, (name, ex_name)
    # the same cable under another cable (gaps); a cut right across a crossing can still
    # lose a branch (measured: two of these nine cuts at ~0.5, the others >= 0.94), hence
    # the mean
    covs = []
    for seed in range(3):
        cut = cut_mask(m, 1, np.random.default_rng(seed))
        assert cut.sum() < m.sum()
        c = registry.create("centerline", "thinning", n_points=200).extract(cut)
        sk_cut = np.column_stack(np.nonzero(skeletonize(cut))[::-1]).astype(float)
        covs.append(coverage(sk_cut, c))
    assert np.mean(covs) >= 0.75, covs


def test_median_is_numpys_median():
    # route's branch-width median: the same float as np.median (odd and even lengths,
    # float32 distance-map values with ties, float64)
    from rodexp.plugins.centerline.route import _median

    rng = np.random.default_rng(5)
    for n in range(1, 40):
        for div in (1.0, 3.0, 7.0):
            a = (rng.integers(0, 12, n) / div).astype(np.float32)
            assert _median(a) == float(np.median(a))
            b = rng.normal(size=n)
            assert _median(b) == float(np.median(b))
        # integer pixels (e.g. uint8 widths): averaged without overflow, as np.median does
        c = rng.integers(200, 256, n).astype(np.uint8)
        assert _median(c) == float(np.median(c))


def test_route_node_guess_starts_the_window_at_the_nearest_node():
    # pixels of a 12 px wide rod around a curve: the guessed node is within 2 nodes of the
    # nearest one, and the windowed search from it finds exactly the nearest node
    from scipy.spatial import cKDTree

    from rodexp.plugins.centerline import ordering
    from rodexp.plugins.centerline.route import route_node_guess

    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 1.0, 900)
    P = np.column_stack([100 + 600 * t, 300 + 150 * np.sin(6 * t)])
    X = np.round(P[rng.integers(0, len(P), 3000)] + rng.uniform(-6, 6, (3000, 2)))
    for k in (80, 200):
        W = ordering.resample(P, k)
        exact = cKDTree(W).query(X)[1]
        g = route_node_guess(P, X, k, 12)
        assert g.min() >= 0 and g.max() <= k - 1
        assert np.abs(g - exact).max() <= 2
        assert np.array_equal(ordering.chain_assign(X.astype(np.float32), W, g, 3), exact)
    # degenerate routes: one point, or every point the same
    assert np.all(route_node_guess(P[:1], X, 50, 12) == 0)
    assert np.all(route_node_guess(np.repeat(P[:1], 5, axis=0), X, 50, 12) == 0)


def test_route_node_guess_far_from_the_route_and_for_dense_chains():
    """A pixel more than 8 grid cells from every route point (a dense chain on a wide rod:
    cells of 1-2 px, or a pixel off the band) gets its nearest route point's node, and the
    windowed search from the guesses finds a node about as near as the nearest; no pixels,
    no guesses."""
    from scipy.spatial import cKDTree

    from rodexp.plugins.centerline import ordering
    from rodexp.plugins.centerline.route import route_node_guess

    P = np.column_stack([np.linspace(0.0, 1000.0, 1001), np.zeros(1001)])
    assert route_node_guess(P, np.array([[500.0, 40.0]]), 100, 4)[0] == 50
    rng = np.random.default_rng(5)
    t = np.linspace(0.0, 1.0, 820)
    P = np.column_stack([100 + 700 * t, 300 + 60 * np.sin(5 * t)])
    X = np.round(P[rng.integers(0, len(P), 4000)] + rng.uniform(-8.5, 8.5, (4000, 2)))
    for k in (300, 400):  # node spacing 2.6 and 2 px: grid cells of 1 px, the band 8.5
        W = ordering.resample(P, k)
        exact = cKDTree(W).query(X)[1]
        g = route_node_guess(P, X, k, 13)
        assert np.abs(g - exact).max() <= 5
        # the window then finds the nearest node or one at most 1.5 px farther (without
        # the exact fallback, pixels beyond the dilation's reach got node 0: 100s of px)
        a = ordering.chain_assign(X.astype(np.float32), W, g, 3)
        extra = np.linalg.norm(X - W[a], axis=1) - np.linalg.norm(X - W[exact], axis=1)
        assert extra.max() <= 1.5 and np.mean(a != exact) <= 0.06
    assert route_node_guess(P, np.zeros((0, 2)), 50, 12).shape == (0,)


def _random_masks(n: int, seed: int = 0):
    """Random bool masks: discs, rings and lines (some touching the border), speckle."""
    rng = np.random.default_rng(seed)
    for i in range(n):
        h, w = int(rng.integers(1, 60)), int(rng.integers(1, 60))
        m = np.zeros((h, w), np.uint8)
        for _ in range(int(rng.integers(0, 4))):
            cv2.circle(m, (int(rng.integers(-5, w + 5)), int(rng.integers(-5, h + 5))),
                       int(rng.integers(1, 25)), 1, int(rng.integers(-1, 6)))
            cv2.line(m, (int(rng.integers(-5, w + 5)), int(rng.integers(-5, h + 5))),
                     (int(rng.integers(-5, w + 5)), int(rng.integers(-5, h + 5))), 1,
                     int(rng.integers(1, 5)))
        if i % 3 == 0:
            m[rng.random((h, w)) < 0.03] = 1
        yield m > 0


def test_component_shortcuts_match_labelling():
    """select_components' shortcuts (one top-level contour = one component; 16-bit labels)
    give exactly what 32-bit labelling gives: the same count and the same kept mask."""
    from rodexp.plugins.centerline.mask import MaskConfig, label_components, select_components

    cfg = MaskConfig()
    n_single = n_multi = 0
    for m in _random_masks(600):
        m8 = m.astype(np.uint8)
        n_ref, lab_ref = cv2.connectedComponents(m8, connectivity=8)
        n16, lab16 = label_components(m8)
        assert n16 == n_ref and np.array_equal(lab16, lab_ref)
        for mm in (m, m8 * 255):
            keep, info = select_components(mm, cfg, None, extra_frac=0.01)
            assert info["n_components"] == n_ref - 1
            assert keep.dtype == bool and keep.shape == m.shape
            if n_ref <= 2:
                assert np.array_equal(keep, lab_ref > 0)
            else:  # components=auto without markers: the largest and those >= 1 % of it
                areas = np.bincount(lab_ref.ravel(), minlength=n_ref).astype(float)
                areas[0] = 0
                ids = np.flatnonzero(areas >= max(0.01 * areas.max(), cfg.min_component_px))
                ids = np.union1d(ids, [int(np.argmax(areas))])
                assert np.array_equal(keep, np.isin(lab_ref, ids))
                assert info["n_components_kept"] == len(ids)
        n_single += n_ref <= 2
        n_multi += n_ref > 2
    assert n_single > 100 and n_multi > 100  # both paths were exercised


def test_keep_labels_is_the_lookup_of_the_kept_labels():
    """mask._keep_labels (cv2.LUT on 8-bit labels up to 256 labels, else NumPy) equals
    ``lut[labels]`` for 16- and 32-bit labels, on both sides of 256 labels."""
    from rodexp.plugins.centerline.mask import _keep_labels

    rng = np.random.default_rng(3)
    for n in (2, 3, 17, 255, 256, 257, 1000):
        for dtype in (np.uint16, np.int32):
            labels = rng.integers(0, n, (37, 53)).astype(dtype)
            keep = np.unique(rng.integers(0, n, max(1, n // 3)))
            lut = np.zeros(n, bool)
            lut[keep] = True
            out = _keep_labels(labels, n, keep)
            assert out.dtype == bool and out.shape == labels.shape
            assert np.array_equal(out, lut[labels])


def test_trace_walks_every_pixel_once():
    """route._trace on random skeletons (rings without a node included): every skeleton
    pixel lies on exactly one branch, except nodes (ends and junction pixels), and
    consecutive pixels of a branch are neighbours."""
    from skimage.morphology import skeletonize

    from rodexp.plugins.centerline.route import _neighbours, _trace

    rings = []
    for r in range(3, 15):  # plain rings: skeletons without any node
        ring = np.zeros((40, 40), np.uint8)
        cv2.circle(ring, (20, 20), r, 1, 1 + r % 3)
        rings.append(ring > 0)
    n_rings = 0
    for m in [*rings, *_random_masks(300, seed=1)]:
        pix, nb = _neighbours(skeletonize(m))
        branches, cl, _ = _trace(nb)
        deg = (nb >= 0).sum(axis=1)
        count = np.zeros(len(nb), int)
        for b in branches:
            inner = b.px[1:-1] if len(b.px) > 1 else b.px
            if b.a == b.b and b.a < -1 - len(nb):  # a ring: starts and ends on one pixel
                n_rings += 1
                inner = b.px[:-1]
            np.add.at(count, inner, 1)
            for p, q in zip(b.px[:-1], b.px[1:], strict=True):
                assert q in nb[p]
        assert np.all(count[deg == 2] == 1)
        assert np.array_equal(count[deg != 2], (deg[deg != 2] == 0).astype(int))
    assert n_rings >= len(rings)
