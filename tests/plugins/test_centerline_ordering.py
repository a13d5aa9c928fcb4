"""Shared ordering / resampling code of the centerline extractors."""

import numpy as np
import pytest

from rodexp.plugins.centerline import ordering


def known_curve(n=60):
    s = np.linspace(0, 1, n)
    return np.column_stack([300 * s, 60 * np.sin(2 * np.pi * s)])


@pytest.mark.parametrize("seed", range(5))
def test_order_points_recovers_scrambled_curve(seed):
    P = known_curve()
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(P))
    X = P[perm] + rng.normal(0, 0.3, size=P.shape)
    order = ordering.order_points(X)
    assert sorted(order.tolist()) == list(range(len(P)))
    recovered = perm[order]
    if recovered[0] > recovered[-1]:
        recovered = recovered[::-1]
    np.testing.assert_array_equal(recovered, np.arange(len(P)))


def test_order_points_with_side_points_inserts_them():
    P = known_curve(40)
    X = np.vstack([P, P[10] + [0.0, 2.0], P[25] + [0.0, -2.0]])
    order = ordering.order_points(X)
    assert len(order) == len(X)
    chain = X[order]
    # the chain is not much longer than the curve itself
    assert ordering.arc_length(chain)[-1] < 1.1 * ordering.arc_length(P)[-1]


def test_resample_is_equidistant_and_keeps_ends():
    P = known_curve(200)
    Q = ordering.resample(P[np.r_[0:200:7, 199]], 50)
    assert Q.shape == (50, 2)
    np.testing.assert_allclose(Q[0], P[0])
    np.testing.assert_allclose(Q[-1], P[-1])
    assert ordering.spacing_spread(Q) < 0.05


def test_polyline_distance():
    P = np.array([[0.0, 0.0], [10.0, 0.0]])
    d = ordering.polyline_distance(np.array([[5.0, 3.0], [-4.0, 3.0], [12.0, 0.0]]), P)
    np.testing.assert_allclose(d, [3.0, 5.0, 2.0])


def test_self_crossings():
    t = np.linspace(0.2, 2 * np.pi + 1.0, 80)  # passes the origin twice, inside the chain
    eight = np.column_stack([np.sin(t), np.sin(t) * np.cos(t)])
    assert ordering.self_crossings(eight) >= 1
    assert ordering.self_crossings(known_curve()) == 0


def test_reference_point_rules():
    P = np.array([[10.0, 5.0], [3.0, 8.0], [1.0, 20.0]])
    np.testing.assert_array_equal(ordering.reference_point(P, "left"), P[-1])
    np.testing.assert_array_equal(ordering.reference_point(P, "right"), P[0])
    np.testing.assert_array_equal(ordering.reference_point(P, "top"), P[0])
    np.testing.assert_array_equal(ordering.reference_point(P, "point", [0, 0]), [0, 0])
    with pytest.raises(ValueError, match="allowed"):
        ordering.reference_point(P, "middle")
    np.testing.assert_array_equal(ordering.orient(P, [1.0, 19.0]), P[::-1])


def test_join_chains_orders_pieces():
    P = known_curve(90)
    pieces = [P[60:][::-1], P[:30], P[30:60]]
    J = ordering.join_chains(pieces)
    if np.linalg.norm(J[0] - P[0]) > np.linalg.norm(J[-1] - P[0]):
        J = J[::-1]
    np.testing.assert_allclose(J, P)


def test_extend_ends_reaches_the_tip():
    # a 5 px wide horizontal band from u = 0 to 100; chain ends 6 px inside
    uu, vv = np.meshgrid(np.arange(0, 101), np.arange(-2, 3))
    pix = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    chain = np.column_stack([np.linspace(6, 94, 12), np.zeros(12)])
    E = ordering.extend_ends(chain, pix, half_width=2.5, reach=20.0)
    assert E[0, 0] == pytest.approx(2.5) and E[-1, 0] == pytest.approx(97.5)


def test_extend_ends_raster_search_is_the_full_search():
    # pixels of a curved band in raster order (as cv2.findNonZero gives them): the row
    # window of raster=True sees the same pixels as the full box test, so the same ends
    rng = np.random.default_rng(3)
    for _ in range(20):
        a = rng.uniform(0.2, 1.5)
        m = np.zeros((120, 160), bool)
        uu, vv = np.meshgrid(np.arange(160), np.arange(120))
        m |= np.abs(vv - (60 + 30 * np.sin(a * uu / 25.0))) <= rng.uniform(1.5, 5.0)
        vv, uu = np.nonzero(m)
        off = rng.integers(0, 50, 2)
        pix = np.column_stack([uu, vv]).astype(float) + off
        cu = np.linspace(12.0, 148.0, 15)  # the chain ends 12 px inside the band
        chain = np.column_stack([cu, 60 + 30 * np.sin(a * cu / 25.0)]) + off
        chain = chain + rng.normal(0.0, 0.7, chain.shape)
        reach = float(rng.uniform(5.0, 30.0))
        full = ordering.extend_ends(chain, pix, 2.5, reach=reach)
        fast = ordering.extend_ends(chain, pix, 2.5, reach=reach, raster=True)
        assert np.array_equal(full, fast)
        assert not np.array_equal(full, chain)  # the ends did move


def test_regularize_removes_back_and_forth():
    P = np.column_stack([np.arange(20.0), np.zeros(20)])
    Z = P.copy()
    Z[[7, 8]] = Z[[8, 7]]  # a local swap: the chain steps back
    R = ordering.regularize(Z)
    assert np.all(np.diff(R[:, 0]) > 0)


def test_chain_is_folded():
    P = known_curve(50)
    assert not ordering.chain_is_folded(P)
    F = P.copy()
    F[20:30] = F[20:30][::-1]
    assert ordering.chain_is_folded(F)


def test_chain_assign_window_is_the_textbook_search():
    # the windowed search by a table of candidates: the same node as the textbook
    # expression (clip the window, squared distances, first minimum), float32 and float64
    rng = np.random.default_rng(8)
    for dtype in (np.float32, np.float64):
        for M, K, win in ((500, 40, 3), (2000, 150, 3), (300, 12, 5)):
            X = rng.uniform(0, 400, (M, 2)).astype(dtype)
            X[::7] = np.round(X[::7])  # ties on a pixel grid
            W = np.round(rng.uniform(0, 400, (K, 2)) * 2) / 2
            prev = rng.integers(0, K, M)
            cand = np.clip(prev[:, None] + np.arange(-win, win + 1)[None, :], 0, K - 1)
            Wf = W.astype(np.float32)
            du = X[:, 0, None] - Wf[cand, 0]
            dv = X[:, 1, None] - Wf[cand, 1]
            ref = cand[np.arange(M), np.argmin(du * du + dv * dv, axis=1)]
            assert np.array_equal(ordering.chain_assign(X, W, prev, win), ref)


def test_chain_assign_first_search_is_the_nearest_node():
    # prev None: the exact nearest node, by all distances (K <= 64) or a k-d tree (more);
    # both against the textbook argmin in float64 (random points: no ties)
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(9)
    for M, K in ((700, 50), (3000, 64), (1500, 200), (5000, 12)):
        X = rng.uniform(0, 600, (M, 2))
        W = rng.uniform(0, 600, (K, 2))
        ref = np.argmin(((X[:, None, :] - W[None, :, :]) ** 2).sum(-1), axis=1)
        got = ordering.chain_assign(X.astype(np.float32), W, None, 3)
        assert np.array_equal(got, ref)
        assert np.array_equal(got, cKDTree(W).query(X)[1])
