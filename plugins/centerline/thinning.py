"""Centerline ``thinning``: skeleton -> pixel graph -> longest path (the paper's baseline).

The paper's baseline uses OpenCV's ``ximgproc.thinning`` (opencv-contrib), which
opencv-python-headless lacks; scikit-image's ``skeletonize`` (Zhang's method) takes its place.

1. Fill the mask's holes smaller than ``min_loop_px`` (speckle), skeletonize it.
2. Pixel graph: 8-connected skeleton pixels, edge weight 1 (side) or sqrt 2 (diagonal); a
   diagonal edge is left out when a 4-connected detour through a skeleton pixel exists, so
   the graph has no spurious 3-cycles and its cyclomatic number E - V + C counts the real
   loops of the skeleton (``last_info_["skeleton_loops"]``; a self-crossing rod has >= 1).
3. ``traversal: straight`` (default) and a skeleton with loops (a self-crossing rod): walk
   straight through every crossing (``straight_walk``), the way the rod itself runs.
   Otherwise, with two markers (BGR input): the shortest skeleton path between the skeleton
   pixels nearest the two markers (``marker_path``), so spurs and blobs touching the rod
   are left out. Otherwise, per graph component: the longest geodesic path (two Dijkstra sweeps:
   farthest node from any node, then the farthest node from that one). This prunes every
   spur, since a spur is never part of the longest path between the two far ends.
4. Components whose path is shorter than ``min_piece_px`` are dropped (unless it is the only
   one); the rest (a rod split by an occluder) are joined end to end
   (``ordering.join_chains``).
5. The staircase pixel path is smoothed by a moving average over ``smooth_px`` pixels (ends
   kept) before the pipeline resamples it to ``n_points``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rodexp.interfaces import ObservationError

from . import ordering
from .mask import fill_small_holes
from .pipeline import BaseExtractor, ExtractorConfig

__all__ = [
    "ThinningConfig",
    "ThinningExtractor",
    "longest_paths",
    "marker_path",
    "skeleton_curve",
    "skeleton_graph",
    "straight_walk",
]


@dataclass
class ThinningConfig(ExtractorConfig):
    min_piece_px: float = 10.0
    traversal: str = "straight"  # straight (through crossings) | longest (longest path only)
    smooth_px: int = 7

    def validate(self) -> None:
        super().validate()
        if self.traversal not in ("straight", "longest"):
            raise ValueError(f"traversal {self.traversal!r} not in ('straight', 'longest')")
        if self.smooth_px < 1:
            raise ValueError(f"smooth_px must be >= 1, got {self.smooth_px}")


def skeleton_graph(sk: np.ndarray):
    """Graph of the skeleton ``sk`` (h, w) bool. Returns (pixels (n, 2) as (u, v), csr graph,
    number of loops E - V + C, component labels (n,))."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    vv, uu = np.nonzero(sk)
    n = len(vv)
    h, w = sk.shape
    lab = np.full((h + 2, w + 2), -1, dtype=np.int64)
    lab[vv + 1, uu + 1] = np.arange(n)
    rows, cols, wts = [], [], []
    for dv, du in ((0, 1), (1, 0), (1, 1), (1, -1)):
        nb = lab[vv + 1 + dv, uu + 1 + du]
        ok = nb >= 0
        if dv and du:
            # skip the diagonal when a side-neighbour path exists (avoids 3-cycles)
            side = (lab[vv + 1, uu + 1 + du] >= 0) | (lab[vv + 1 + dv, uu + 1] >= 0)
            ok &= ~side
        rows.append(np.arange(n)[ok])
        cols.append(nb[ok])
        wts.append(np.full(int(ok.sum()), np.sqrt(2.0) if (dv and du) else 1.0))
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    wt = np.concatenate(wts)
    G = coo_matrix((wt, (r, c)), shape=(n, n)).tocsr()
    G = G + G.T
    ncomp, labels = connected_components(G, directed=False)
    loops = int(len(r) - n + ncomp)
    return np.column_stack([uu, vv]).astype(float), G, loops, labels


def longest_paths(G, labels: np.ndarray, min_nodes: int = 2) -> list[tuple[float, np.ndarray]]:
    """Per component with >= ``min_nodes`` nodes: (length, node indices of its longest
    geodesic path), found by two Dijkstra sweeps."""
    from scipy.sparse.csgraph import dijkstra

    out = []
    counts = np.bincount(labels)
    for comp in np.flatnonzero(counts >= min_nodes):
        start = int(np.flatnonzero(labels == comp)[0])
        d0 = dijkstra(G, indices=start)
        d0 = np.where(np.isfinite(d0), d0, -1.0)
        a = int(np.argmax(d0))
        da, pred = dijkstra(G, indices=a, return_predecessors=True)
        da = np.where(np.isfinite(da), da, -1.0)
        b = int(np.argmax(da))
        path = [b]
        while path[-1] != a and pred[path[-1]] >= 0:
            path.append(int(pred[path[-1]]))
        out.append((float(da[b]), np.asarray(path[::-1])))
    if not out and len(labels):
        out.append((0.0, np.array([0])))
    return out


def _branch_orders(Gb, blab: np.ndarray, nb: int) -> list[np.ndarray]:
    """Pixel order (local indices) of each simple branch of the junction-free graph ``Gb``:
    depth-first from one of its ends (a simple path is visited in order)."""
    from scipy.sparse.csgraph import depth_first_order

    deg = np.diff(Gb.indptr)
    order = np.argsort(blab, kind="stable")
    bounds = np.searchsorted(blab[order], np.arange(nb + 1))
    out = []
    for b in range(nb):
        members = order[bounds[b]:bounds[b + 1]]
        if len(members) <= 2:
            out.append(members)
            continue
        tips = members[deg[members] <= 1]
        start = int(tips[0]) if len(tips) else int(members[0])
        out.append(depth_first_order(Gb, start, directed=False,
                                     return_predecessors=False))
    return out


def straight_walk(pix: np.ndarray, G, width: float, start=None) -> np.ndarray | None:
    """Traverse a skeleton with crossings the way a rod does: straight through each crossing.

    Junction pixels (degree >= 3) are grouped into clusters; clusters joined by a branch
    shorter than ``1.5 width`` (a crossing that thinning split into two junctions) are merged.
    From each branch with a free end, walk: at every cluster continue on the unused branch
    whose initial direction is closest to the arriving direction (directions over
    ``2 width`` px); the longest walk wins. Returns its pixel path (K, 2), or None when the
    skeleton has no junction or no free end (then the longest path is used)."""
    from scipy.sparse.csgraph import connected_components

    n = len(pix)
    deg = np.diff(G.indptr)
    junction = deg >= 3
    if not junction.any() or junction.all():
        return None
    jidx = np.flatnonzero(junction)
    bidx = np.flatnonzero(~junction)
    nj, jlab = connected_components(G[jidx][:, jidx], directed=False)
    cl = np.full(n, -1)
    cl[jidx] = jlab
    Gb = G[bidx][:, bidx].tocsr()
    nb, blab = connected_components(Gb, directed=False)
    branches = [bidx[o] for o in _branch_orders(Gb, blab, nb)]

    def end_cluster(p: int) -> int:
        js = [int(cl[j]) for j in G.indices[G.indptr[p]:G.indptr[p + 1]] if cl[j] >= 0]
        return js[0] if js else -1

    ends = [(end_cluster(int(b[0])), end_cluster(int(b[-1]))) for b in branches]
    lengths = [float(np.sum(np.linalg.norm(np.diff(pix[b], axis=0), axis=1))) + 1.0
               for b in branches]
    parent = list(range(nj))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    internal = set()
    for i, (a, b) in enumerate(ends):
        if a >= 0 and b >= 0 and a != b and lengths[i] < 1.5 * width:
            parent[find(a)] = find(b)
            internal.add(i)
    ends = [(find(a) if a >= 0 else -1, find(b) if b >= 0 else -1) for a, b in ends]
    at: dict[int, list[tuple[int, int]]] = {}
    for i, (a, b) in enumerate(ends):
        if i in internal:
            continue
        if a >= 0:
            at.setdefault(a, []).append((i, 0))
        if b >= 0:
            at.setdefault(b, []).append((i, 1))
    k = max(2, int(round(2 * width)))

    def direction(i: int, from_end: int) -> np.ndarray:
        P = pix[branches[i]] if from_end == 0 else pix[branches[i]][::-1]
        d = P[min(k, len(P) - 1)] - P[0]
        return d / max(np.linalg.norm(d), 1e-9)

    starts = [(i, e) for i, (a, b) in enumerate(ends) if i not in internal
              for e, c in ((0, a), (1, b)) if c < 0]
    if not starts:
        return None
    if start is not None:  # walk from the free end nearest the first marker only
        tip = [pix[branches[i][0 if e == 0 else -1]] for i, e in starts]
        starts = [starts[int(np.argmin(np.linalg.norm(np.asarray(tip) - start, axis=1)))]]
    best, best_len = None, -1.0
    for i0, e0 in starts:
        used = {i0}
        seq = [(i0, e0)]
        total = lengths[i0]
        i, e = i0, e0
        while True:
            c = ends[i][1 - e]  # the cluster at the far end
            if c < 0:
                break
            d_in = -direction(i, 1 - e)
            cands = [(float(d_in @ direction(j, ej)), j, ej) for j, ej in at.get(c, [])
                     if j not in used]
            if not cands:
                break
            _, j, ej = max(cands)
            used.add(j)
            seq.append((j, ej))
            total += lengths[j]
            i, e = j, ej
        if total > best_len:
            best, best_len = seq, total
    parts = [pix[branches[i]] if e == 0 else pix[branches[i]][::-1] for i, e in best]
    return np.vstack(parts)


def smooth_path(P: np.ndarray, window: int) -> np.ndarray:
    """Moving average of the ordered pixel path P (K, 2) over ``window`` points; the window
    shrinks towards the ends, which stay fixed."""
    P = np.asarray(P, dtype=float)
    k = len(P)
    if window <= 1 or k < 3:
        return P
    half = min(window // 2, (k - 1) // 2)
    cs = np.vstack([np.zeros((1, 2)), np.cumsum(P, axis=0)])
    i = np.arange(k)
    hw = np.minimum(np.minimum(i, k - 1 - i), half)
    return (cs[i + hw + 1] - cs[i - hw]) / (2 * hw + 1)[:, None]


def marker_path(pix: np.ndarray, G, labels: np.ndarray, markers: np.ndarray,
                max_dist: float = 60.0) -> np.ndarray | None:
    """The shortest skeleton path between the skeleton pixels nearest the two markers (the
    chain linking the grippers: spurs and blobs touching the rod are not on it). None when
    a marker has no skeleton pixel within ``max_dist`` px or the two lie on different
    skeleton components."""
    from scipy.sparse.csgraph import dijkstra

    d0 = np.linalg.norm(pix - markers[0], axis=1)
    d1 = np.linalg.norm(pix - markers[1], axis=1)
    a, b = int(np.argmin(d0)), int(np.argmin(d1))
    if d0[a] > max_dist or d1[b] > max_dist or labels[a] != labels[b] or a == b:
        return None
    _, pred = dijkstra(G, indices=a, return_predecessors=True)
    path = [b]
    while path[-1] != a and pred[path[-1]] >= 0:
        path.append(int(pred[path[-1]]))
    if path[-1] != a:
        return None
    return pix[np.asarray(path[::-1])]


def skeleton_curve(prep: Any, info: dict, traversal: str = "straight",
                   min_piece_px: float = 10.0, smooth_px: int = 7,
                   min_loop_px: int = 50) -> np.ndarray:
    """Ordered polyline (K, 2) in frame pixels along the skeleton of ``prep.mask`` (steps
    1-5 of the module docstring); diagnostics go into ``info``."""
    from skimage.morphology import skeletonize

    m = prep.mask
    vv, uu = np.nonzero(m)
    if len(vv) == 0:
        raise ObservationError("thinning: the rod mask is empty")
    v0, u0 = int(vv.min()), int(uu.min())
    crop = fill_small_holes(m[v0:vv.max() + 1, u0:uu.max() + 1], min_loop_px)
    sk = skeletonize(crop)
    if not sk.any():
        raise ObservationError("thinning: the rod mask has an empty skeleton")
    pix, G, loops, labels = skeleton_graph(sk)
    info["skeleton_px"] = int(len(pix))
    info["skeleton_loops"] = loops
    off = np.array([u0 + prep.offset[0], v0 + prep.offset[1]], dtype=float)
    walk = None
    mk = None if prep.markers is None else np.asarray(prep.markers, float) - off
    if traversal == "straight" and loops > 0 and labels.max() == 0:
        width = float(len(vv)) / max(float(len(pix)), 1.0)
        walk = straight_walk(pix, G, width, None if mk is None else mk[0])
    info["straight_walk"] = walk is not None
    linked = None
    if walk is None and mk is not None:
        linked = marker_path(pix, G, labels, mk)
    info["marker_path"] = linked is not None
    if walk is not None:
        chains = [smooth_path(walk, smooth_px) + off]
    elif linked is not None:
        chains = [smooth_path(linked, smooth_px) + off]
    else:
        paths = longest_paths(G, labels)
        paths.sort(key=lambda t: -t[0])
        keep = [p for p in paths if p[0] >= min_piece_px] or paths[:1]
        info["skeleton_pieces"] = len(keep)
        chains = [smooth_path(pix[idx], smooth_px) + off for _, idx in keep]
    if loops > 0:
        info["loops_found"] = max(loops, info.get("loops_found", 0))
    return ordering.join_chains(chains)


class ThinningExtractor(BaseExtractor):
    """Skeleton-thinning centerline extractor; see the module docstring."""

    Config = ThinningConfig
    smooth_chain = False  # the chain is smooth already

    def _curve(self, X: np.ndarray, prep: Any, info: dict, frac: float = 1.0) -> np.ndarray:
        c = self.cfg
        return skeleton_curve(prep, info, c.traversal, c.min_piece_px, c.smooth_px,
                              c.min_loop_px)
