"""Ordering, end extension, equidistant resampling and checks of 2-D point chains (pixels).

Pure functions on NumPy arrays, shared by every extractor. Points are (u, v) pixels.

Ordering unordered points (the paper only cites its sorting step, qi2020adaptive; this is our
own design): build the Euclidean minimum spanning tree of the points, take its *diameter*
(the longest path between two leaves, found by two tree sweeps) as the backbone, then insert
every off-backbone point (side twigs that the rod's thickness or noise produce) where it
lengthens the chain least (cheapest insertion, ends included). For points sampled along one
open curve the MST is close to the curve itself, so the backbone is the curve in order.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "arc_length",
    "chain_assign",
    "chain_is_folded",
    "extend_ends",
    "join_chains",
    "order_points",
    "orient",
    "polyline_distance",
    "reference_point",
    "regularize",
    "resample",
    "self_crossings",
    "segment_lengths",
    "spacing_spread",
]


def arc_length(P: np.ndarray) -> np.ndarray:
    """(K,) cumulative arc length of the polyline P (K, 2), starting at 0."""
    P = np.asarray(P, dtype=float)
    return np.concatenate([[0.0], np.cumsum(segment_lengths(P))])


def segment_lengths(P: np.ndarray) -> np.ndarray:
    """(K - 1,) lengths of the steps of the float polyline P (K, 2): the values of
    ``np.linalg.norm(np.diff(P, axis=0), axis=1)`` (a row's two squares summed, the root),
    computed per coordinate column, without reductions over rows of two."""
    if P.ndim != 2 or P.shape[1] != 2 or P.dtype != np.float64:
        return np.linalg.norm(np.diff(P, axis=0), axis=1)
    du = np.diff(P[:, 0])
    dv = np.diff(P[:, 1])
    du *= du
    dv *= dv
    du += dv
    return np.sqrt(du, out=du)


def resample(P: np.ndarray, n: int) -> np.ndarray:
    """(n, 2) points equidistant in arc length along the polyline P (K, 2), first and last
    points kept. Duplicate consecutive points are harmless."""
    P = np.asarray(P, dtype=float)
    if len(P) == 0:
        raise ValueError("cannot resample an empty polyline")
    if len(P) == 1:
        return np.repeat(P, n, axis=0)
    s = arc_length(P)
    if s[-1] <= 0:
        return np.repeat(P[:1], n, axis=0)
    t = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(t, s, P[:, 0]), np.interp(t, s, P[:, 1])])


def spacing_spread(P: np.ndarray) -> float:
    """(max - min) / mean of the consecutive point distances (0 for perfectly equidistant)."""
    d = np.linalg.norm(np.diff(np.asarray(P, dtype=float), axis=0), axis=1)
    m = float(d.mean()) if len(d) else 0.0
    return float((d.max() - d.min()) / m) if m > 0 else 0.0


def polyline_distance(Q: np.ndarray, P: np.ndarray) -> np.ndarray:
    """(M,) distance of each point of Q (M, 2) to the polyline P (K, 2)."""
    Q = np.asarray(Q, dtype=float).reshape(-1, 2)
    P = np.asarray(P, dtype=float).reshape(-1, 2)
    if len(P) == 1:
        return np.linalg.norm(Q - P[0], axis=1)
    a = P[:-1]
    ab = P[1:] - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    aq = Q[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("mkj,kj->mk", aq, ab) / L2, 0.0, 1.0)
    d = aq - t[..., None] * ab[None]
    return np.sqrt(np.min(np.einsum("mkj,mkj->mk", d, d), axis=1))


def _distances(X: np.ndarray) -> np.ndarray:
    dx = X[:, 0, None] - X[None, :, 0]
    dy = X[:, 1, None] - X[None, :, 1]
    return np.sqrt(dx * dx + dy * dy)


def chain_assign(X: np.ndarray, W: np.ndarray, prev: np.ndarray | None,
                 window: int) -> np.ndarray:
    """(M,) index of the nearest node of the chain W (K, 2) for each point X (M, 2).

    ``prev`` None: the exact nearest node: for a short chain (K <= 64, the servo loop's
    50 nodes) all M K squared distances in float32 (half the time of a k-d tree there; a
    tie closer than float32's rounding may pick the other node), else a k-d tree. Else
    only the nodes ``prev - window .. prev + window`` along the chain are searched
    (M (2 window + 1) distances instead of M K): exact as long as no point's nearest node
    moved by more than ``window`` indices since ``prev``."""
    if prev is None:
        if len(W) <= 64:
            return _nearest_brute(np.asarray(X, dtype=np.float32),
                                  np.asarray(W, dtype=np.float32))
        from scipy.spatial import cKDTree

        return cKDTree(np.asarray(W, dtype=np.float64)).query(
            np.asarray(X, dtype=np.float64), k=1)[1].astype(np.intp)
    K = len(W)
    # the candidates of a point depend on its previous node only: a (K, 2 window + 1)
    # table of candidate nodes and their coordinates, read by row for each point (a row
    # gather instead of clipping and gathering M (2 window + 1) indices); the squared
    # distances (w - x)^2 + (w - y)^2 in float32, in place (w - x = -(x - w) exactly, so
    # the same values as the textbook (x - w)^2 + (y - w)^2 and the same argmin)
    cand = np.clip(np.arange(K)[:, None] + np.arange(-window, window + 1)[None, :], 0, K - 1)
    X = np.asarray(X)
    Wf = np.asarray(W, dtype=np.float32)
    dt = np.result_type(X.dtype, np.float32)  # the dtype of X - Wf
    # (rows gathered with np.take: a third of the cost of fancy indexing on these sizes)
    du = np.take(Wf[cand, 0], prev, axis=0).astype(dt, copy=False)
    du -= X[:, 0, None]
    du *= du
    dv = np.take(Wf[cand, 1], prev, axis=0).astype(dt, copy=False)
    dv -= X[:, 1, None]
    dv *= dv
    du += dv
    return np.take(cand.ravel(), np.asarray(prev) * cand.shape[1] + np.argmin(du, axis=1))


def _nearest_brute(X: np.ndarray, W: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """(M,) index of the nearest of the K points W (K, 2) for each point X (M, 2), float32,
    by all squared distances (in chunks of ``chunk`` points: at most chunk K floats)."""
    out = np.empty(len(X), dtype=np.intp)
    wu, wv = W[None, :, 0], W[None, :, 1]
    for s in range(0, len(X), chunk):
        x = X[s:s + chunk]
        du = x[:, 0, None] - wu
        du *= du
        dv = x[:, 1, None] - wv
        dv *= dv
        du += dv
        out[s:s + chunk] = du.argmin(axis=1)
    return out


def mst_parents(D: np.ndarray) -> np.ndarray:
    """Prim's minimum spanning tree on the dense distance matrix D (M, M): parent of each node
    (-1 for the root, node 0). O(M^2), vectorised per step."""
    m = len(D)
    parent = np.full(m, -1, dtype=int)
    Dc = np.array(D, dtype=float, copy=True)
    Dc[:, 0] = np.inf  # a node in the tree is never "closer" again: its column is inf
    best = Dc[0].copy()
    src = np.zeros(m, dtype=int)
    for _ in range(m - 1):
        j = int(best.argmin())
        parent[j] = src[j]
        Dc[:, j] = np.inf
        best[j] = np.inf
        row = Dc[j]
        closer = row < best
        np.copyto(best, row, where=closer)
        src[closer] = j
    return parent


def _tree_diameter(parent: np.ndarray, D: np.ndarray) -> list[int]:
    """Node path of the longest path (by length) of the tree given by ``parent``."""
    m = len(parent)
    par = parent.tolist()
    w = D[np.arange(m), np.maximum(parent, 0)].tolist()  # edge length to the parent
    adj: list[list[tuple[int, float]]] = [[] for _ in range(m)]
    for j, p in enumerate(par):
        if p >= 0:
            adj[j].append((p, w[j]))
            adj[p].append((j, w[j]))

    def sweep(a: int):
        dist = [-1.0] * m
        pred = [-1] * m
        dist[a] = 0.0
        stack = [a]
        while stack:
            x = stack.pop()
            dx = dist[x]
            for y, wy in adj[x]:
                if dist[y] < 0:
                    dist[y] = dx + wy
                    pred[y] = x
                    stack.append(y)
        return max(range(m), key=dist.__getitem__), pred

    a, _ = sweep(0)
    b, pred = sweep(a)
    path = [b]
    while path[-1] != a:
        path.append(pred[path[-1]])
    return path[::-1]


def order_points(X: np.ndarray, insert: bool = True) -> np.ndarray:
    """Indices that order the unordered points X (M, 2) into one chain (see module doc).

    Returns (M,) a permutation: MST backbone plus cheapest insertion of the other points
    (``insert=False``: the backbone's indices only)."""
    X = np.asarray(X, dtype=float)
    m = len(X)
    if m <= 2:
        return np.arange(m)
    D = _distances(X)
    path = _tree_diameter(mst_parents(D), D)
    on = np.zeros(m, bool)
    on[path] = True
    rest = np.flatnonzero(~on)
    if len(rest) and insert:
        # nearest to the backbone first
        rest = rest[np.argsort(D[np.ix_(rest, path)].min(axis=1))]
        chain = list(path)
        for x in rest:
            c = np.asarray(chain)
            inner = D[c[:-1], x] + D[x, c[1:]] - D[c[:-1], c[1:]]
            k = int(np.argmin(inner))
            best = inner[k]
            if D[x, c[0]] < best:
                chain.insert(0, int(x))
            elif D[x, c[-1]] < best:
                chain.append(int(x))
            else:
                chain.insert(k + 1, int(x))
        path = chain
    return np.asarray(path, dtype=int)


def orient(P: np.ndarray, ref_px) -> np.ndarray:
    """P reversed if its last point is nearer to ``ref_px`` than its first point."""
    P = np.asarray(P)
    r = np.asarray(ref_px, dtype=float)
    if np.linalg.norm(P[-1] - r) < np.linalg.norm(P[0] - r):
        return P[::-1].copy()
    return P


def reference_point(P: np.ndarray, rule: str, point=None) -> np.ndarray:
    """The reference an ordered chain P starts from when there are no markers.

    rule ``left`` / ``right`` / ``top`` / ``bottom``: the chain end with the smaller u /
    larger u / smaller v / larger v; ``point``: ``point`` (u, v) itself."""
    P = np.asarray(P, dtype=float)
    a, b = P[0], P[-1]
    if rule == "point":
        if point is None:
            raise ValueError("order_from='point' needs order_from_px = [u, v]")
        return np.asarray(point, dtype=float)
    key = {"left": (0, min), "right": (0, max), "top": (1, min), "bottom": (1, max)}
    if rule not in key:
        raise ValueError(
            f"unknown ordering rule {rule!r}; allowed: left, right, top, bottom, point"
        )
    axis, pick = key[rule]
    return a if pick(a[axis], b[axis]) == a[axis] else b


def self_crossings(P: np.ndarray) -> int:
    """Number of crossings between non-adjacent segments of the polyline P (K, 2)."""
    P = np.asarray(P, dtype=float)
    if len(P) < 4:
        return 0
    k = len(P) - 1
    i, j = _pairs(k)
    ax, ay = P[:-1, 0], P[:-1, 1]
    dx, dy = np.diff(P[:, 0]), np.diff(P[:, 1])
    # segment i (A_i + s d_i) vs segment j (A_j + t d_j), non-adjacent pairs only
    ux, uy = ax[j] - ax[i], ay[j] - ay[i]  # A_j - A_i
    dxi, dyi, dxj, dyj = dx[i], dy[i], dx[j], dy[j]
    s1 = dxi * uy - dyi * ux
    s2 = dxi * (uy + dyj) - dyi * (ux + dxj)  # B_j - A_i = A_j - A_i + d_j
    s3 = dyj * ux - dxj * uy  # cross(d_j, A_i - A_j)
    s4 = dyj * (ux - dxi) - dxj * (uy - dyi)  # cross(d_j, B_i - A_j)
    return int(np.count_nonzero((s1 * s2 < 0) & (s3 * s4 < 0)))


_PAIRS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _pairs(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j), j >= i + 2, of k segments (cached)."""
    p = _PAIRS.get(k)
    if p is None:
        p = np.triu_indices(k, 2)
        if len(_PAIRS) < 64:
            _PAIRS[k] = p
    return p


def chain_is_folded(W: np.ndarray, gap_factor: float = 3.0) -> bool:
    """True when the node chain W (K, 2) (a trained 1-D SOM) looks folded or tangled: some
    consecutive gap exceeds ``gap_factor`` x the median gap (+1 px), or the chain crosses
    itself. Cheap (no ordering); callers then compare against ``order_points``."""
    W = np.asarray(W, dtype=float)
    if len(W) < 4:
        return False
    g = np.linalg.norm(np.diff(W, axis=0), axis=1)
    med = float(np.median(g))
    if med <= 0 or g.max() > gap_factor * med + 1.0:
        return True
    return self_crossings(W) > 0


def regularize(P: np.ndarray, max_turn_rad: float = np.pi / 2, passes: int = 5,
               smooth: bool = True) -> np.ndarray:
    """Smooth an ordered chain P (K, 2) of cluster centres at the scale of its spacing.

    Cluster centres of a rod a few pixels wide can sit side by side, so an ordering may step
    back and forth; a rod cannot turn by more than ``max_turn_rad`` within one node spacing.
    Interior points where the chain turns by more than that are dropped (repeated up to
    ``passes`` times), then (``smooth``) a (1/4, 1/2, 1/4) moving average is applied (ends
    fixed)."""
    P = np.asarray(P, dtype=float)
    cos_max = np.cos(max_turn_rad)
    for _ in range(passes):
        if len(P) < 4:
            break
        a = P[1:-1] - P[:-2]
        b = P[2:] - P[1:-1]
        na = np.linalg.norm(a, axis=1)
        nb = np.linalg.norm(b, axis=1)
        cosang = np.einsum("ij,ij->i", a, b) / np.maximum(na * nb, 1e-12)
        bad = (cosang < cos_max) | (na < 1e-9) | (nb < 1e-9)
        if not bad.any():
            break
        keep = np.ones(len(P), bool)
        idx = np.flatnonzero(bad) + 1
        keep[idx[::2]] = False  # drop every other flagged point per pass (neighbours stay)
        P = P[keep]
    if smooth and len(P) >= 3:
        Q = P.copy()
        Q[1:-1] = 0.25 * P[:-2] + 0.5 * P[1:-1] + 0.25 * P[2:]
        P = Q
    return P


def extend_ends(P: np.ndarray, pixels: np.ndarray, half_width: float, reach: float,
                raster: bool = False) -> np.ndarray:
    """Move each end of the ordered chain P (K, 2) out to the rod's tip.

    Clustering methods leave the end nodes about half a node spacing inside the rod. For each
    end: take the mask pixels within ``reach`` of the end point, project them onto the outward
    end tangent, and move the end to the farthest projection minus ``half_width`` (a rod
    drawn with a round cap extends half its width beyond the centerline's end). Ends never
    move inwards.

    ``raster``: the pixels (M, 2) are in raster order (v non-decreasing, as
    ``cv2.findNonZero`` and ``np.nonzero`` give them): the box test then reads only the
    rows within ``reach`` (+1, found by bisection) of the end instead of all M pixels --
    the same pixels pass, in the same order, so the result is the same."""
    P = np.array(P, dtype=float, copy=True)
    if len(P) < 3 or len(pixels) == 0:
        return P
    X = np.asarray(pixels, dtype=float)
    for end, inner in ((0, min(3, len(P) - 1)), (-1, -1 - min(3, len(P) - 1))):
        e = P[end]
        t = e - P[inner]
        n = np.linalg.norm(t)
        if n <= 1e-9:
            continue
        t /= n
        Xe = X
        if raster:
            lo, hi = np.searchsorted(X[:, 1], [e[1] - reach - 1.0, e[1] + reach + 1.0])
            Xe = X[lo:hi]
        box = Xe[(np.abs(Xe[:, 0] - e[0]) <= reach) & (np.abs(Xe[:, 1] - e[1]) <= reach)]
        near = box[np.linalg.norm(box - e, axis=1) <= reach]
        if len(near) == 0:
            continue
        rel = near - e
        along = rel @ t
        across = np.abs(rel @ np.array([-t[1], t[0]]))
        ok = across <= max(half_width * 1.5, 1.5)
        if not np.any(ok):
            continue
        ext = float(along[ok].max()) - half_width
        if ext > 0:
            P[end] = e + ext * t
    return P


def join_chains(chains: list[np.ndarray], start=None, end=None,
                max_exhaustive: int = 4) -> np.ndarray:
    """Join several ordered polylines into one.

    Without ``start``: begin with the longest piece and repeatedly attach the piece whose end
    is nearest to either end of the growing chain (reversed as needed). With ``start``
    (u, v), e.g. the first marker, and up to ``max_exhaustive`` pieces: the order and
    orientation of the pieces minimising |start - first point| + the gaps between pieces
    (+ |last point - end| when ``end``, the second marker, is given); a gripper marker
    lying over the rod's middle cuts it next to the marker, so the nearest piece end alone
    is ambiguous. More pieces: greedy from the piece with an end nearest ``start``,
    attaching to the tail only."""
    import itertools

    pieces = [np.asarray(c, dtype=float) for c in chains if len(c)]
    if not pieces:
        raise ValueError("no chain to join")
    if start is not None and 1 < len(pieces) <= max_exhaustive:
        st = np.asarray(start, dtype=float)
        en = None if end is None else np.asarray(end, dtype=float)
        heads = [(c[0], c[-1]) for c in pieces]
        best, best_cost = None, np.inf
        for perm in itertools.permutations(range(len(pieces))):
            for flips in itertools.product((False, True), repeat=len(pieces)):
                cost = 0.0
                prev = st
                for i, f in zip(perm, flips, strict=True):
                    a, b = heads[i][::-1] if f else heads[i]
                    cost += float(np.linalg.norm(a - prev))
                    prev = b
                if en is not None:
                    cost += float(np.linalg.norm(prev - en))
                if cost < best_cost:
                    best, best_cost = (perm, flips), cost
        perm, flips = best
        return np.vstack([pieces[i][::-1] if f else pieces[i]
                          for i, f in zip(perm, flips, strict=True)])
    if start is not None:
        st = np.asarray(start, dtype=float)
        d = [min(np.linalg.norm(c[0] - st), np.linalg.norm(c[-1] - st)) for c in pieces]
        first = pieces.pop(int(np.argmin(d)))
        chain = orient(first, st)
        ends_allowed = (True,)
    else:
        pieces.sort(key=lambda c: -arc_length(c)[-1])
        chain = pieces.pop(0)
        ends_allowed = (False, True)
    while pieces:
        best = None
        for i, c in enumerate(pieces):
            for at_end in ends_allowed:
                e = chain[-1] if at_end else chain[0]
                for rev in (False, True):
                    cc = c[::-1] if rev else c
                    # attach cc after the chain (at_end) or before it
                    d = np.linalg.norm((cc[0] if at_end else cc[-1]) - e)
                    if best is None or d < best[0]:
                        best = (d, i, at_end, rev)
        _, i, at_end, rev = best
        c = pieces.pop(i)
        c = c[::-1] if rev else c
        chain = np.vstack([chain, c]) if at_end else np.vstack([c, chain])
    return chain
