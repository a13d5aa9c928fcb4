"""Centerline ``thinning``: skeleton -> pixel graph -> one path (the paper's baseline).

The paper's baseline uses OpenCV's ``ximgproc.thinning`` (opencv-contrib), which
opencv-python-headless lacks; scikit-image's ``skeletonize`` (Zhang's method) takes its place.

``traversal: straight`` (default): the rod's route (``route.py``): the skeleton graph with
spurs pruned, walked straight through every self-crossing by minimal bending and bridged
across gaps where the two ends line up, so the one path covers the whole rod, loops
included. The route's pixel path is smoothed by a moving average over ``smooth_px`` pixels
(ends kept).

``traversal: longest`` (the paper's baseline, kept for comparison):

1. Fill the mask's holes smaller than ``min_loop_px`` (speckle), skeletonize it.
2. Pixel graph: 8-connected skeleton pixels, edge weight 1 (side) or sqrt 2 (diagonal); a
   diagonal edge is left out when a 4-connected detour through a skeleton pixel exists, so
   the graph has no spurious 3-cycles and its cyclomatic number E - V + C counts the real
   loops of the skeleton (``last_info_["skeleton_loops"]``; a self-crossing rod has >= 1).
3. Per graph component: the longest geodesic path (two Dijkstra sweeps: farthest node from
   any node, then the farthest node from that one). This prunes every spur, since a spur is
   never part of the longest path between the two far ends; it also skips every loop.
4. Components whose path is shorter than ``min_piece_px`` are dropped (unless it is the only
   one); the rest (a rod split by an occluder) are joined end to end
   (``ordering.join_chains``), then smoothed as above.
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
    "skeleton_curve",
    "skeleton_graph",
    "smooth_path",
]


@dataclass
class ThinningConfig(ExtractorConfig):
    min_piece_px: float = 10.0
    traversal: str = "straight"  # straight (the route: through crossings and gaps) | longest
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


def skeleton_curve(prep: Any, info: dict, min_piece_px: float = 10.0, smooth_px: int = 7,
                   min_loop_px: int = 50) -> np.ndarray:
    """The paper's baseline: ordered polyline (K, 2) in frame pixels along the longest
    skeleton path of each piece of ``prep.mask``, pieces joined end to end (steps 1-4 of
    the module docstring); diagnostics go into ``info``."""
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

    @property
    def uses_route(self) -> bool:
        return self.cfg.traversal == "straight"

    def _curve(self, X: np.ndarray, prep: Any, info: dict, frac: float = 1.0,
               rt: Any = None) -> np.ndarray:
        c = self.cfg
        if rt is not None:
            f = int(rt.info.get("skeleton_scale", 1))
            return smooth_path(rt.points, max(1, int(round(c.smooth_px / f))))
        return skeleton_curve(prep, info, c.min_piece_px, c.smooth_px, c.min_loop_px)
