"""One ordered route through the whole rod: skeleton graph, crossings resolved, gaps bridged.

Every extractor gets the rod's topology from here (``route``), then refines the geometry
its own way (thinning: the route itself, smoothed; SOM and k-means: nodes / centres started
on the route, ordered as the route is). Our own design; the crossing rule follows the idea
of mBEST (Choi et al., RA-L 2023: at an intersection, take the branch pairing of minimal
bending energy), nothing of its code.

Lengths below are in units of the rod's width ``w`` (pixels, ``2 area / perimeter`` of the
mask), so one set of limits serves a 4 px sim rod and a 13 px cable in a photograph.

1. **Skeleton.** Holes smaller than ``min_loop_px`` are filled (speckle; a thin sliver,
   the background between two strands that touch, is kept), the mask is
   downsampled by ``f = floor(w / downsample_width_px)`` (1 to 4; a wide cable loses
   nothing, thinning gets f^2 to f^3 times faster) and skeletonized (Zhang's method,
   scikit-image). A rod downsampled at all (f >= 2) is downsampled as far as keeps it
   ``downsample_min_width_px`` wide on the small grid, ``f = floor(w /
   downsample_min_width_px)``: on the mbest_s1 masks (w 12-13 px) 4 px (f = 3) keeps
   every coverage within 0.001 of 4.5 px (f = 2) and makes the route 10-17 % cheaper; 3
   px (f = 4) loses the gap masks (worst 0.93 -> 0.52: strands merge). A narrow rod
   keeps the 4.5 px rule: a sim rod (4 px) whose width estimate grows to 8-9 px with
   clutter touching it stays at f = 1 (f = 2 there made the clutter frames' errors up
   to 0.05 px worse).
2. **Graph.** 8-connected skeleton pixels; a diagonal step is dropped where a 4-connected
   detour exists, so pixel degrees are honest. Pixels of degree >= 3 are junctions;
   touching junction pixels form one junction *cluster*. The skeleton is cut into
   *branches* (pixel chains between clusters and free ends).
3. **Spurs and foreign branches.** A branch from a free end to a cluster shorter than
   ``spur_w`` w is a thinning artefact (a blunt end, a bump) and is removed; repeated while
   spurs remain. A branch (at least w long) whose median half width (distance transform
   at its skeleton pixels) is more than ``max_width_ratio`` or less than
   ``min_width_ratio`` x the median over the whole skeleton is not rod (a blob or a thin
   line touching it) and is removed too (after step 4's merging).
4. **Crossings.** Clusters joined by a branch shorter than ``merge_w`` w are one crossing
   (two strands crossing at a shallow angle overlap over a few widths: thinning gives two
   junctions and a shared stub). At a crossing, each incident branch is *trimmed* by
   ``trim_w`` w (thinning bends the skeleton towards the junction) and gets a *port*: its
   trimmed end point p and the inward direction d fitted over the next ``tangent_w`` w.
   Ports are paired by minimal bending: pairing a with b costs theta_a^2 + theta_b^2, the
   turning angles of the path d_a -> chord (p_b - p_a) -> -d_b (the discrete bending
   energy of the connection); the pairing (perfect matching, every one enumerated for up
   to 10 ports, greedy beyond) of least total cost wins. A port may stay unpaired (it is
   then a free end: a rod end touching the rod, a T) at ``unpaired_cost``; a pair whose
   cost exceeds ``max_pair_cost`` is never made. Paired ports are joined by a cubic Hermite
   connector (tangents d_a and -d_b): the path walks straight through the crossing and on
   along the same strand, loops included. Connector points are labelled ``CROSSING``.
   Where the second-best pairing costs less than ``ambiguous_cost`` more (two strands
   crossing at a shallow angle can be paired either way with almost the same bending), the
   crossing is *ambiguous* (``info["ambiguous_crossings"]``): the extractor's ``observe``
   then takes, of the pairings, the one that matches the previous frame (``flips``).
5. **Chains.** Branches and connectors form chains from free end to free end. A closed
   chain (no free end: a mis-paired crossing, or an end hidden inside one) is opened at its
   costliest connector.
6. **Gaps** (``bridge_gaps``). Chain ends are joined across a gap (the rod under an
   occluder, another cable on top) when they line up; with D the gap length, theta_a and
   theta_b the angles between each end's outward tangent (fitted over ``tangent_w`` w,
   ``trim_w`` w from the tip: the skeleton's tip hooks along the edge that cut the rod)
   and the gap chord, less atan(w / D) (a lateral offset within
   one rod width is no turn):

   - D <= ``max_gap_w`` w and D <= ``max_gap_frac`` x the visible length of the two chains,
   - theta_a, theta_b <= ``max_gap_turn_rad``,
   - theta_a + theta_b <= ``gap_turn_slack_rad`` + D ``max_gap_curvature_w`` / w (the
     bridge's mean curvature at most ``max_gap_curvature_w`` / w, with a slack for the
     error of the two end directions, each estimated over a few widths).

   Two ends within ``overlap_end_w`` w whose tangents are anti-parallel within
   ``overlap_end_turn_rad`` (side by side: an occluder lying along the cable leaves a sliver
   of its edge beside the cut end) are a candidate whatever the chord's direction, at
   theta_a = theta_b = half their misalignment.

   A bridge costs theta_a^2 + theta_b^2 + ``gap_length_cost`` D / w (bending first: where a
   gap hides a crossing, the nearest end is often the other strand's). Chain ends linked by
   candidate bridges form groups; in a group of up to 8 ends the matching of least total
   cost wins (an end left unbridged costs ``gap_unpaired_cost``; ends it leaves unbridged
   are then bridged where a candidate between two of them remains), larger groups are
   matched greedily; bridges are then made cheapest first, each end once, never closing a cycle.
   A closed chain among other pieces (a loop whose crossing is hidden) is first opened
   where another chain's end comes nearest. With markers, an end within ``marker_reach_w``
   w of a marker that lies ahead of it (within 45 deg of its outward tangent) is the rod's
   end at its gripper and is never bridged. Bridge points (cubic Hermite, the gap) are
   labelled ``INTERPOLATED``; ``info["gaps_bridged"]`` counts them, ``info["gap_px"]``
   lists their lengths and ``info["gap_turn_rad"]`` the larger end turn of each.
6b. **Splices** (``splice``). After the route is chosen (step 7), a piece left over
   that is at least ``splice_min_w`` w long is spliced *into* the route where both its
   ends line up with one route point R_i: a loop of the cable whose self-crossing lies
   under an occluder (the visible rod turns at the crossing, the loop is cut off on both
   sides of it). The route becomes R[:i], a bridge R_i -> a, the piece a -> b, a bridge
   b -> R_i, R[i:]; each bridge passes the gap limits of step 6 with the route's tangent
   at R_i (fitted over ``tangent_w`` w, arriving for the first bridge, leaving for the
   second) and its length <= ``splice_max_gap_w`` w, but each end turn <=
   ``splice_turn_rad`` (46 deg: stricter than a plain bridge's 92 deg, because a splice
   adds a whole piece). Of all i and both orientations the least total bridge cost wins;
   repeated while a piece can be spliced. This is safe by geometry: the piece plus its
   two bridges form a closed curve leaving and re-entering R_i along the route, so it
   turns by 2 pi in all; with each bridge end turning <= 46 deg, the piece itself must
   carry most of that turning -- a loop. A straight or gently bent piece of another
   cable never qualifies, nor a U whose ends point at the route from the side (tested).
   Measured on the issue-20 gap masks: the spliced bridges turn <= 0.72 rad and are
   1.8 to 4.3 w long. Bridge points are ``INTERPOLATED``; ``info["pieces_spliced"]``
   counts the splices, and their two bridges each are counted in ``gaps_bridged`` and
   listed in ``gap_px`` / ``gap_turn_rad``.
7. **The route.** With two markers: the chain whose ends lie nearest the two markers
   (within ``marker_reach_w`` w + the marker offset); otherwise the longest chain. Chains
   left over are reported (``info["route_dropped_px"]``, their skeleton length).

The route is in frame pixels (u, v), one point per skeleton pixel (times f), with a
``labels`` array (K,): ``SKELETON``, ``CROSSING`` or ``INTERPOLATED``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "CROSSING",
    "INTERPOLATED",
    "SKELETON",
    "Route",
    "RouteConfig",
    "hermite",
    "route",
    "route_labels",
    "route_node_guess",
    "skeleton_of",
]

SKELETON, CROSSING, INTERPOLATED = 0, 1, 2


@dataclass
class RouteConfig:
    """Limits of the route (lengths in rod widths w, angles in radians); see the module doc."""

    downsample_width_px: float = 4.5  # skeleton on the mask downsampled by floor(w / this)
    downsample_min_width_px: float = 4.0  # ... and, once downsampled, floor(w / this)
    max_downsample: int = 4
    spur_w: float = 1.5
    max_width_ratio: float = 1.8  # branches wider than this x the rod's median: clutter
    min_width_ratio: float = 0.5  # and thinner than this (0: keep every width)
    merge_w: float = 3.5
    overlap_w: float = 15.0  # a shared stub between two Y junctions up to this long
    overlap_turn_rad: float = 0.8  # Y: both branches within 46 deg of the stub's direction
    trim_w: float = 1.0
    tangent_w: float = 2.0
    unpaired_cost: float = 2.5  # cost of leaving one port unpaired (theta^2 units) ...
    unpaired_len_w: float = 4.0  # ... scaled by min(1, length / this x w) for a free stub
    max_pair_cost: float = 2.0  # two turns of 57 deg (or one of 81): never paired
    ambiguous_cost: float = 1.0  # a second pairing within this of the best: ambiguous
    bridge_gaps: bool = True
    max_gap_w: float = 30.0
    max_gap_frac: float = 0.7
    max_gap_turn_rad: float = 1.6  # 92 deg between each end's tangent and the gap chord
    gap_length_cost: float = 0.05  # bridge cost: theta_a^2 + theta_b^2 + this x D / w
    gap_unpaired_cost: float = 1.5  # an end left unbridged (in the matching of a group)
    max_gap_curvature_w: float = 0.5  # mean curvature of a bridge <= 0.5 / w
    gap_turn_slack_rad: float = 0.35  # + this much turning (end directions are estimates)
    marker_reach_w: float = 6.0
    min_piece_w: float = 2.0  # chains shorter than this x w are never the route
    overlap_end_w: float = 1.5  # ends within 1.5 w, side by side ...
    overlap_end_turn_rad: float = 0.5  # ... and within 29 deg of one direction: bridged
    splice: bool = True  # pieces left over spliced into the route (a loop under an occluder)
    splice_max_gap_w: float = 30.0  # each of the two splice bridges <= this x w
    splice_min_w: float = 8.0  # only pieces at least this x w long are spliced
    splice_turn_rad: float = 0.8  # each end of a splice bridge within 46 deg of its chord
    min_component_frac: float = 0.01  # mask pieces kept for the route (mask.py, extra_frac)

    def validate(self) -> None:
        for k in ("downsample_width_px", "downsample_min_width_px", "spur_w", "merge_w",
                  "tangent_w", "max_gap_w", "max_gap_frac", "max_gap_turn_rad",
                  "max_gap_curvature_w", "marker_reach_w", "splice_max_gap_w", "splice_turn_rad"):
            if not getattr(self, k) > 0:
                raise ValueError(f"route.{k} must be > 0, got {getattr(self, k)}")
        for k in ("trim_w", "unpaired_cost", "max_pair_cost", "min_piece_w", "splice_min_w",
                  "overlap_end_w", "overlap_end_turn_rad"):
            if getattr(self, k) < 0:
                raise ValueError(f"route.{k} must be >= 0, got {getattr(self, k)}")
        if not 1 <= self.max_downsample <= 8:
            raise ValueError(f"route.max_downsample must be in [1, 8], got "
                             f"{self.max_downsample}")


@dataclass
class Route:
    """points: (K, 2) frame pixels (u, v) in order; labels: (K,) SKELETON / CROSSING /
    INTERPOLATED; width: rod width w (px); info: diagnostics (see the module doc);
    skeleton: (M, 2) pixels of every skeleton branch kept as rod (what the route should
    cover)."""

    points: np.ndarray
    labels: np.ndarray
    width: float
    info: dict[str, Any]
    skeleton: np.ndarray | None = None  # (M, 2) the rod's skeleton (spurs, clutter out)
    pixels: np.ndarray | None = None  # the rod's mask pixels along the route (pipeline)


# ---------------------------------------------------------------------------- skeleton
def _outline(mask: np.ndarray, min_loop_px: int) -> tuple[np.ndarray, float, int]:
    """One contour pass over the bool ``mask``: (the mask with holes smaller than
    ``min_loop_px`` filled, the rod width 2 area / perimeter, the number of larger holes:
    the rod's closed loops)."""
    import cv2

    m8 = mask.astype(np.uint8)
    contours, hier = cv2.findContours(m8, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if hier is None:
        return mask, 1.0, 0
    small, per, loops = [], 0.0, 0
    for c, h in zip(contours, hier[0], strict=True):
        if h[3] >= 0 and cv2.contourArea(c) < min_loop_px and not _sliver(c):
            small.append(c)
            continue
        per += cv2.arcLength(c, True)
        loops += int(h[3] >= 0)
    if small:
        cv2.drawContours(m8, small, -1, 1, -1)
        mask = m8 > 0
    area = float(cv2.countNonZero(m8))
    return mask, max(1.0, 2.0 * area / max(per, 1.0)), loops


def _sliver(contour: np.ndarray, min_len_px: float = 8.0, min_elongation: float = 3.0
            ) -> bool:
    """A hole that is a thin sliver (at least ``min_len_px`` long, ``min_elongation`` times
    longer than wide): the background between two strands that touch, not speckle."""
    import cv2

    if len(contour) < 3:
        return False
    (_, _), (a, b), _ = cv2.minAreaRect(contour)
    lo, hi = min(a, b), max(a, b)
    return hi >= min_len_px and hi >= min_elongation * max(lo, 1.0)


def skeleton_of(mask: np.ndarray, f: int) -> tuple[np.ndarray, np.ndarray]:
    """(skeleton, small): the skeleton (bool image) of the bool ``mask`` downsampled by the
    integer factor ``f`` (a pixel (u', v') of the small grid is the frame pixel
    (f u' + (f - 1) / 2, f v' + (f - 1) / 2) of ``mask``), and that downsampled mask."""
    from skimage.morphology import skeletonize

    if f > 1:
        import cv2

        h, w = mask.shape
        H, W = -(-h // f) * f, -(-w // f) * f
        m8 = np.zeros((H, W), np.uint8)
        m8[:h, :w] = mask
        small = cv2.resize(m8 * 255, (W // f, H // f), interpolation=cv2.INTER_AREA) >= 128
    else:
        small = mask
    return skeletonize(small), small


_DIRS = ((0, 1), (1, 0), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


def _nonzero(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.nonzero`` of the 2-D bool image (rows, columns as intp, raster order) by
    ``cv2.findNonZero`` (the same raster order; a tenth of np.nonzero's cost on a
    skeleton)."""
    import cv2

    if img.dtype != bool or img.ndim != 2 or not img.flags.c_contiguous or not img.size:
        return np.nonzero(img)
    pts = cv2.findNonZero(img.view(np.uint8))
    if pts is None:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    pts = pts.reshape(-1, 2)
    return pts[:, 1].astype(np.intp), pts[:, 0].astype(np.intp)


def _neighbours(sk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Skeleton pixels (n, 2) as (v, u) and their neighbour table (n, 8) (-1: none); a
    diagonal neighbour is left out when a side neighbour connects to it as well."""
    vv, uu = _nonzero(sk)
    n = len(vv)
    h, w = sk.shape
    W = w + 2
    lab = np.full((h + 2) * W, -1, dtype=np.int32 if n < 2**31 - 1 else np.int64)
    at = (vv + 1) * W + (uu + 1)  # flat index of each pixel in the padded grid
    lab[at] = np.arange(n)
    # column-major: each direction's column is written, and reduced over per pixel
    # (``_trace``), in one contiguous pass
    nb = np.empty((n, 8), dtype=np.int64, order="F")
    for k, (dv, du) in enumerate(_DIRS):
        nb[:, k] = lab[at + (dv * W + du)]
    for k in range(4, 8):
        dv, du = _DIRS[k]
        # the two side neighbours of this diagonal are columns of nb already
        side = (nb[:, _DIRS.index((0, du))] >= 0) | (nb[:, _DIRS.index((dv, 0))] >= 0)
        nb[side, k] = -1
    return np.column_stack([vv, uu]), nb


# ---------------------------------------------------------------------------- graph
@dataclass
class _Branch:
    px: list[int]  # pixel indices in order
    a: int  # vertex at px[0]: cluster id >= 0, or -1 - pixel for a free end
    b: int
    length: float
    alive: bool = True


def _trace(nb: np.ndarray) -> tuple[list[_Branch], np.ndarray, list[list[int]]]:
    """Cut the skeleton into branches. Returns (branches, cluster id per pixel (-1: none),
    junction pixels per cluster)."""
    n = len(nb)
    valid = nb >= 0
    degv = valid.sum(axis=1)
    deg = degv.tolist()
    # a pixel of degree 2 has two neighbours, n1 + n2 = the row's sum + its 6 entries of
    # -1 (neighbour tables are symmetric): the walk leaves it by the one it did not come
    # from, (n1 + n2) - prev
    two = (nb.sum(axis=1) + (8 - degv)).tolist()
    is_node_a = degv != 2
    nodes = np.flatnonzero(is_node_a).tolist()
    rows = nb[nodes].tolist()
    node_nb = {p: [x for x in row if x >= 0] for p, row in zip(nodes, rows, strict=True)}
    cl = [-1] * n
    clusters: list[list[int]] = []
    for p in nodes:
        if deg[p] >= 3 and cl[p] < 0:
            cid = len(clusters)
            stack, members = [p], []
            cl[p] = cid
            while stack:
                x = stack.pop()
                members.append(x)
                for y in node_nb[x]:
                    if deg[y] >= 3 and cl[y] < 0:
                        cl[y] = cid
                        stack.append(y)
            clusters.append(members)
    is_node = is_node_a.tolist()
    seen_edge: set[tuple[int, int]] = set()
    branches: list[_Branch] = []
    walked: list[list[int]] = []
    for p in nodes:
        clp = cl[p]
        vp = clp if clp >= 0 else -1 - p
        for q in node_nb[p]:
            if (p, q) in seen_edge or (clp >= 0 and clp == cl[q]):
                continue
            path = [p, q]
            add = path.append
            prev, cur = p, q
            while not is_node[cur]:
                prev, cur = cur, two[cur] - prev
                add(cur)
            walked.append(path)
            seen_edge.add((cur, prev))
            vq = cl[cur] if cl[cur] >= 0 else -1 - cur
            branches.append(_Branch(path, vp, vq, 0.0))
        if deg[p] == 0:
            branches.append(_Branch([p], vp, vp, 0.0))
    done_a = is_node_a.copy()
    if walked:  # every pixel of a branch between nodes is walked (marked here, once)
        done_a[np.concatenate(walked)] = True
    if not done_a.all():
        done = done_a.tolist()
        for p in np.flatnonzero(~done_a).tolist():  # rings without a node
            if done[p]:
                continue
            path = [p]
            done[p] = True
            prev, cur = p, int(nb[p].max())
            while not done[cur]:
                done[cur] = True
                path.append(cur)
                prev, cur = cur, two[cur] - prev
            path.append(p)
            vid = -2 - n - len(branches)
            branches.append(_Branch(path, vid, vid, 0.0))
    return branches, np.asarray(cl), clusters


def route_labels(rt: Route, k: int) -> np.ndarray:
    """(k,) labels of k points equidistant along the route (the label of the route point
    at the same arc length)."""
    P = rt.points
    if len(P) < 2:
        return np.full(k, SKELETON)
    from .ordering import segment_lengths

    s = np.concatenate([[0.0], np.cumsum(segment_lengths(np.asarray(P, dtype=float)))])
    t = np.linspace(0.0, s[-1], k)
    idx = np.clip(np.searchsorted(s, t), 0, len(P) - 1)
    return np.asarray(rt.labels)[idx]


def route_node_guess(points: np.ndarray, X: np.ndarray, k: int, cell: int) -> np.ndarray:
    """(M,) for each pixel X (M, 2) (u, v), the index of the node, of k nodes equidistant
    along the route ``points`` (K, 2), at the arc length of a route point near it: a
    start for the windowed nearest-node search (``ordering.chain_assign``) of a chain
    started on the route, instead of an exact search over every node.

    The route point is looked up on a grid of ``cell`` px (at most half the node spacing;
    the callers pass the rod width w): route points mark their cells with their arc
    length, and unmarked cells take the largest of their 3 x 3 neighbours' (a grey
    dilation, repeated until every pixel's cell has one): a route point within a few
    cells, not always the nearest. Where strands cross, a pixel may get the other
    strand's node; the windowed search then keeps to that strand, at about the same
    distance. The dilation runs at most 8 times; a pixel whose cell is still unmarked
    then (more than 8 cells from the route: a dense chain on a wide rod, or pixels from
    off the band) takes its nearest route point's arc length, found exactly."""
    import cv2

    P = np.ascontiguousarray(points, dtype=float)
    X = np.ascontiguousarray(X, dtype=float)  # a strided subsample: contiguous once
    if len(X) == 0:
        return np.zeros(0, dtype=np.intp)
    if len(P) < 2 or k < 2:
        return np.zeros(len(X), dtype=np.intp)
    # per coordinate column, not per (n, 2) row: the same values (a row's two squares
    # summed, minima), without reductions over rows of two
    du, dv = np.diff(P[:, 0]), np.diff(P[:, 1])
    s = np.concatenate([[0.0], np.cumsum(np.sqrt(du * du + dv * dv))])
    if s[-1] <= 0:
        return np.zeros(len(X), dtype=np.intp)
    # at most half a node spacing: the guess then lies within about a node of the nearest
    cell = max(1, min(int(cell), int(0.5 * s[-1] / (k - 1))))
    lo = np.floor(np.array([min(P[:, 0].min(), X[:, 0].min()),
                            min(P[:, 1].min(), X[:, 1].min())])) - cell
    gp = np.floor((P - lo) / cell).astype(np.intp)
    gx = np.floor((X - lo) / cell).astype(np.intp)
    H = int(max(gp[:, 1].max(), gx[:, 1].max())) + 2
    W = int(max(gp[:, 0].max(), gx[:, 0].max())) + 2
    # each cell holds its route point's arc length + 1 (0: none); cells without one take
    # the largest of their 3 x 3 neighbourhood, repeated until every pixel's cell has one
    # (a pixel lies within w / 2 + 2 px of the route: a few cells); cells read by flat
    # index
    grid = np.zeros((H, W), dtype=np.float32)
    grid[gp[:, 1], gp[:, 0]] = s + 1.0
    at = gx[:, 1] * W + gx[:, 0]
    val = np.take(grid.ravel(), at)
    ker = np.ones((3, 3), np.uint8)
    for _ in range(8):
        if val.min() > 0:
            break
        grid = np.where(grid > 0, grid, cv2.dilate(grid, ker))
        val = np.take(grid.ravel(), at)
    miss = np.flatnonzero(val <= 0)
    if miss.size:  # beyond the dilation's reach: the nearest route point, exactly
        val = val.astype(float)
        for a in range(0, miss.size, 256):
            idx = miss[a:a + 256]
            D = ((X[idx, None, :] - P[None, :, :]) ** 2).sum(axis=2)
            val[idx] = s[D.argmin(axis=1)] + 1.0
    val = np.where(val > 0, val - 1.0, 0.0)
    j = np.rint(val * ((k - 1) / s[-1])).astype(np.intp)
    return np.minimum(np.maximum(j, 0), k - 1)


def _median(a: np.ndarray) -> float:
    """``float(np.median(a))`` of a non-empty 1-D array without NaN, in a's dtype as
    np.median computes it (partition; the mean of the two middle values for an even
    length), without np.median's generic overhead (it runs per branch)."""
    n = len(a)
    k = n // 2
    if n % 2:
        return float(np.partition(a, k)[k])
    p = np.partition(a, (k - 1, k))
    if p.dtype.kind in "iub":  # np.median averages integers in float64: no overflow
        return (float(p[k - 1]) + float(p[k])) / 2
    with np.errstate(over="ignore"):  # a distance map without background: FLT_MAX, as np.median
        return float((p[k - 1] + p[k]) / 2)


def _norm(v: np.ndarray) -> float:
    """``float(np.linalg.norm(v))`` of a 1-D vector without np.linalg.norm's generic
    overhead (it runs thousands of times per frame on 2-vectors): for float64 the same dot
    product and a correctly rounded square root, so the same value; other dtypes go to
    np.linalg.norm."""
    v = np.asarray(v)
    if v.dtype != np.float64 or v.ndim != 1:
        return float(np.linalg.norm(v))
    return math.sqrt(v.dot(v))


def _path_length(P: np.ndarray) -> float:
    if len(P) < 2:
        return 0.0
    d = np.diff(P, axis=0)
    return float(np.sqrt((d * d).sum(axis=1)).sum())


def hermite(p0: np.ndarray, t0: np.ndarray, p1: np.ndarray, t1: np.ndarray,
            step: float = 1.0) -> np.ndarray:
    """Interior points (m, 2) of the cubic Hermite curve from p0 (unit tangent t0) to p1
    (unit tangent t1), tangent magnitudes = the chord length, about ``step`` px apart
    (end points excluded). (Magnitudes that fit a circular arc were tried: better on
    strongly turning gaps, worse on the common short ones, where the end directions are
    less sure.)"""
    D = _norm(p1 - p0)
    m = int(max(0, math.ceil(D / max(step, 1e-6)) - 1))
    if m == 0:
        return np.zeros((0, 2))
    s = np.linspace(0.0, 1.0, m + 2)[1:-1, None]
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    return h00 * p0 + h10 * D * t0 + h01 * p1 + h11 * D * t1


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    na, nb_ = _norm(a), _norm(b)
    if na < 1e-9 or nb_ < 1e-9:
        return 0.0
    c = float(a @ b) / (na * nb_)
    return math.acos(max(-1.0, min(1.0, c)))


def _direction(P: np.ndarray, k: int, skip: int = 0) -> np.ndarray:
    """Unit outward direction at the start of the path P (ordered away from its end
    point P[0]): the principal axis of P[skip : skip + k + 1] (a least-squares line, robust
    to the skeleton's pixel steps), pointing towards P[0]."""
    n = len(P)
    if n < 2:
        return np.array([1.0, 0.0])
    a = min(skip, max(n - 2, 0))
    Q = P[a:min(n, a + k + 1)]
    chord = Q[0] - Q[-1] if len(Q) >= 2 else P[0] - P[-1]
    if len(Q) >= 3:
        X = Q - Q.mean(axis=0)
        cxx, cxy, cyy = (X[:, 0] ** 2).sum(), (X[:, 0] * X[:, 1]).sum(), (X[:, 1] ** 2).sum()
        ang = 0.5 * math.atan2(2.0 * cxy, cxx - cyy)
        d = np.array([math.cos(ang), math.sin(ang)])
        if d @ chord < 0:
            d = -d
    else:
        d = chord
    nrm = _norm(d)
    return d / nrm if nrm > 1e-9 else np.array([1.0, 0.0])


def _matchings(k: int):
    """Every matching of k items into pairs and singletons, as lists of pairs/singles."""
    if k == 0:
        yield []
        return
    rest = list(range(1, k))
    for sub in _matchings_of(rest):
        yield [(0,)] + sub
    for j in rest:
        others = [x for x in rest if x != j]
        for sub in _matchings_of(others):
            yield [(0, j)] + sub


def _matchings_of(items: list[int]):
    if not items:
        yield []
        return
    a, rest = items[0], items[1:]
    for sub in _matchings_of(rest):
        yield [(a,)] + sub
    for j in rest:
        others = [x for x in rest if x != j]
        for sub in _matchings_of(others):
            yield [(a, j)] + sub


@functools.cache
def _matchings_list(k: int) -> tuple[tuple[tuple[int, ...], ...], ...]:
    """Every matching of the items 0 .. k - 1 into pairs and singletons, in
    ``_matchings_of``'s order: enumerated once per k (crossings meet 2 to 8 ports)."""
    return tuple(tuple(m) for m in _matchings_of(list(range(k))))


def _pair_ports(cost: np.ndarray, single: np.ndarray, max_cost: float,
                runner_up: list | None = None) -> list[tuple[int, int]]:
    """Pairs of least total cost: cost (k, k) of pairing two ports, single (k,) of leaving
    one unpaired; pairs above ``max_cost`` are never made. Exhaustive for up to 8 ports,
    greedy beyond. ``runner_up`` (a list, exhaustive case): receives (cost margin, pairs)
    of the second-best matching with as many pairs as the best."""
    k = len(cost)
    if k <= 1:
        return []
    single = np.asarray(single, dtype=float)
    if k <= 8:
        found = []  # (total cost, pairs)
        # Python floats (the same values as the float64 entries, added in the same order)
        cl = np.asarray(cost, dtype=float).tolist()
        sl = single.tolist()
        for m in _matchings_list(k):
            c = 0.0
            ok = True
            for t in m:
                if len(t) == 1:
                    c += sl[t[0]]
                else:
                    cij = cl[t[0]][t[1]]
                    if cij > max_cost:
                        ok = False
                        break
                    c += cij
            if ok:
                found.append((c, [t for t in m if len(t) == 2]))
        if not found:
            return []
        found.sort(key=lambda x: x[0])
        best_c, best = found[0]
        if runner_up is not None:
            alt = [f for f in found[1:] if len(f[1]) == len(best) and f[1] != best]
            if alt:
                runner_up.append((alt[0][0] - best_c, alt[0][1]))
        return best
    out, used = [], set()
    order = np.dstack(np.unravel_index(np.argsort(cost, axis=None), cost.shape))[0]
    for i, j in order:
        i, j = int(i), int(j)
        if (i >= j or i in used or j in used
                or cost[i, j] > min(max_cost, single[i] + single[j])):
            continue
        out.append((i, j))
        used.update((i, j))
    return out


def _points_at(q: np.ndarray, d: np.ndarray, markers: np.ndarray, reach: float,
               max_angle: float = math.pi / 4) -> bool:
    """The end q (outward unit direction d) lies within ``reach`` of a marker that is
    ahead of it (within ``max_angle`` of d)."""
    for m in markers:
        v = m - q
        n = _norm(v)
        if n <= reach and (n < 1e-9 or float(v @ d) / n >= math.cos(max_angle)):
            return True
    return False


def _match_gaps(cands: list[tuple], n_ends: int, single: float) -> list[tuple]:
    """The bridges to make, cheapest first: candidate bridges (cost, end x, end y, ...) are
    grouped by the chain ends they connect; in each group of up to 8 ends the matching of
    least total cost (an end left unbridged costs ``single``) wins -- where a gap hides a
    crossing, four ends meet and the cheapest single bridge can force a bad second one --
    then ends it left unbridged are bridged where a candidate between two of them remains;
    larger groups are matched greedily."""
    parent = list(range(n_ends))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for c in cands:
        parent[find(c[1])] = find(c[2])
    groups: dict[int, list[tuple]] = {}
    for c in cands:
        groups.setdefault(find(c[1]), []).append(c)
    out = []
    for g in groups.values():
        ids = sorted({c[1] for c in g} | {c[2] for c in g})
        if len(ids) > 8:
            out.extend(sorted(g))
            continue
        pos = {e: i for i, e in enumerate(ids)}
        C = np.full((len(ids), len(ids)), np.inf)
        best: dict[tuple[int, int], tuple] = {}
        for c in g:
            i, j = pos[c[1]], pos[c[2]]
            if c[0] < C[i, j]:
                C[i, j] = C[j, i] = c[0]
                best[(min(i, j), max(i, j))] = c
        pairs = _pair_ports(C, np.full(len(ids), single), np.inf)
        chosen = [best[(min(i, j), max(i, j))] for i, j in pairs]
        used = {c[1] for c in chosen} | {c[2] for c in chosen}
        for c in sorted(g):  # what the matching left unbridged, where still possible
            if c[1] not in used and c[2] not in used:
                chosen.append(c)
                used.update((c[1], c[2]))
        out.extend(chosen)
    return sorted(out)


def _gap_turns(p: np.ndarray, dp: np.ndarray, q: np.ndarray, dq: np.ndarray, w: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised gap geometry of step 6: from points p (n, 2) with outward unit tangents
    dp (n, 2) to points q (n, 2) with outward tangents dq: (D, theta_p, theta_q), the
    gap lengths and the end turns less atan(w / D)."""
    g = q - p
    D = np.sqrt((g * g).sum(axis=1))
    gn = g / np.maximum(D, 1e-9)[:, None]
    lat = np.arctan(w / np.maximum(D, 1e-9))
    tp = np.arccos(np.clip((dp * gn).sum(axis=1), -1.0, 1.0)) - lat
    tq = np.arccos(np.clip(-(dq * gn).sum(axis=1), -1.0, 1.0)) - lat
    return D, np.maximum(tp, 0.0), np.maximum(tq, 0.0)


def _splice(polys: list, lengths: list[float], choice: int, cfg: RouteConfig, w: float,
            f: int, gap_px: list[float], gap_turn: list[float]
            ) -> tuple[list, list[float], int, int]:
    """Step 6b: pieces left over after the bridges spliced *into* the route (a loop whose
    crossing lies under an occluder: both its ends point at one place of the route). See
    the module doc. Returns (polys, lengths, the route's index, pieces spliced)."""
    kk = max(2, int(round(max(3.0, cfg.tangent_w * w) / f)))
    tip = int(round(cfg.trim_w * w / f))
    max_d = cfg.splice_max_gap_w * w
    n_spliced = 0
    for _ in range(len(polys)):
        R, RL = polys[choice]
        K = len(R)
        if K < 2 * kk + 3:
            break
        idx = np.arange(kk, K - kk)
        t_in = R[idx] - R[idx - kk]
        t_in /= np.maximum(np.linalg.norm(t_in, axis=1), 1e-9)[:, None]
        t_out = R[idx + kk] - R[idx]
        t_out /= np.maximum(np.linalg.norm(t_out, axis=1), 1e-9)[:, None]
        Ri = R[idx]
        best = None  # (cost, piece, i, reversed, D1, D2, turn)
        for ci, (Pc, _) in enumerate(polys):
            if ci == choice or lengths[ci] < cfg.splice_min_w * w or len(Pc) < 2 * kk:
                continue
            ends = ((Pc[0], _direction(Pc, kk, tip)), (Pc[-1], _direction(Pc[::-1], kk, tip)))
            for rev in (False, True):
                (a, da), (b, db) = (ends[1], ends[0]) if rev else ends
                # route -> a (enter the piece), piece a -> b, b -> route (leave the piece)
                n = len(idx)
                D1, t1a, t1b = _gap_turns(Ri, t_in, np.broadcast_to(a, (n, 2)),
                                          np.broadcast_to(da, (n, 2)), w)
                D2, t2a, t2b = _gap_turns(np.broadcast_to(b, (n, 2)),
                                          np.broadcast_to(db, (n, 2)), Ri, -t_out, w)
                ok = (D1 <= max_d) & (D2 <= max_d)
                for D, ta, tb in ((D1, t1a, t1b), (D2, t2a, t2b)):
                    ok &= (ta <= cfg.splice_turn_rad) & (tb <= cfg.splice_turn_rad)
                    ok &= ta + tb <= cfg.gap_turn_slack_rad + D * cfg.max_gap_curvature_w / w
                if not ok.any():
                    continue
                cost = (t1a**2 + t1b**2 + t2a**2 + t2b**2
                        + cfg.gap_length_cost * (D1 + D2) / w)
                cost[~ok] = np.inf
                j = int(np.argmin(cost))
                if best is None or cost[j] < best[0]:
                    best = (float(cost[j]), ci, int(idx[j]), rev, float(D1[j]), float(D2[j]),
                            float(max(t1a[j], t1b[j], t2a[j], t2b[j])))
        if best is None:
            break
        _, ci, i, rev, D1, D2, turn = best
        Pc, Lc = polys[ci]
        if rev:
            Pc, Lc = Pc[::-1], Lc[::-1]
        i_in = max(0, i - kk)
        d_a = -_direction(Pc, kk, tip)  # travel direction into the piece at a
        d_b = _direction(Pc[::-1], kk, tip)  # travel direction out of the piece at b
        t_i = R[i] - R[i_in]
        t_i = t_i / max(_norm(t_i), 1e-9)
        t_o = R[min(K - 1, i + kk)] - R[i]
        t_o = t_o / max(_norm(t_o), 1e-9)
        H1 = hermite(R[i], t_i, Pc[0], d_a)
        H2 = hermite(Pc[-1], d_b, R[i], t_o)
        newP = np.vstack([R[:i + 1], H1, Pc, H2, R[i:]])
        newL = np.concatenate([RL[:i + 1], np.full(len(H1), INTERPOLATED), Lc,
                               np.full(len(H2), INTERPOLATED), RL[i:]])
        gap_px.extend([D1, D2])
        gap_turn.extend([turn, turn])
        new_len = lengths[choice] + lengths[ci]
        polys = [p for k, p in enumerate(polys) if k != ci]
        lengths = [x for k, x in enumerate(lengths) if k != ci]
        choice = choice - (ci < choice)
        polys[choice] = [newP, newL]
        lengths[choice] = new_len
        n_spliced += 1
    return polys, lengths, choice, n_spliced


# ---------------------------------------------------------------------------- route
def route(mask: np.ndarray, cfg: RouteConfig | None = None, min_loop_px: int = 50,
          markers: np.ndarray | None = None, width: float | None = None,
          flips: Any = None) -> Route:
    """The ordered route through the rod in the bool ``mask`` (its own pixel frame); see
    the module doc. ``markers``: (2, 2) marker centres (u, v) in the mask's frame or None.
    ``flips``: indices (in the order met, ``info["ambiguous_crossings"]`` of them) of the
    ambiguous crossings to pair the second-best way.
    Raises ValueError for an empty mask."""
    cfg = cfg or RouteConfig()
    mask = np.ascontiguousarray(mask, dtype=bool)
    if not mask.any():
        raise ValueError("route: empty mask")
    info: dict[str, Any] = {}
    import cv2

    u0, v0, bw, bh = cv2.boundingRect(mask.view(np.uint8) if mask.dtype == bool
                                      else (mask != 0).view(np.uint8))
    crop, w_est, loops = _outline(mask[v0:v0 + bh, u0:u0 + bw], min_loop_px)
    w = float(width) if width else w_est
    info["loops_found"] = loops
    f = max(1, math.floor(w / cfg.downsample_width_px))
    if f >= 2:  # a wide rod: as coarse as keeps it downsample_min_width_px wide
        f = max(f, math.floor(w / cfg.downsample_min_width_px))
    f = int(min(cfg.max_downsample, f))
    sk, small = skeleton_of(crop, f)
    if not sk.any():
        sk, small = skeleton_of(crop, 1)
        f = 1
    info["rod_width_px"] = w
    info["skeleton_scale"] = f
    pix_vu, nb = _neighbours(sk)
    off = np.array([u0 + (f - 1) / 2.0, v0 + (f - 1) / 2.0])
    P = pix_vu[:, ::-1].astype(float) * f + off  # (n, 2) frame (u, v)
    branches, cl, clusters = _trace(nb)
    info["skeleton_px"] = int(len(P))
    if branches:
        # the step lengths of all branches end to end at once, each branch's summed over
        # its own slice (the same values, summed as _path_length sums them)
        idx = np.concatenate([b.px for b in branches])
        d = np.diff(P[idx], axis=0)
        step = np.sqrt((d * d).sum(axis=1))
        at = 0
        for b in branches:
            n_px = len(b.px)
            b.length = float(step[at:at + n_px - 1].sum()) if n_px >= 2 else 0.0
            at += n_px
    # half width at each skeleton pixel (distance to the background, small grid)
    dt = cv2.distanceTransform(small.view(np.uint8) if small.flags.c_contiguous
                               else small.astype(np.uint8), cv2.DIST_L2, 3)
    half = dt[pix_vu[:, 0], pix_vu[:, 1]]
    half_med = _median(half) if len(half) else 0.0  # used twice below
    if not width and len(half) >= 10:
        # the rod's width from the skeleton's distance map (a pixel's distance to the
        # background is (W + 1) / 2 at the middle of a W px rod): blobs touching the rod
        # inflate 2 area / perimeter, not this median
        w_dt = f * (2.0 * half_med - 1.0)
        w = max(1.0, min(w, w_dt)) if w_dt > 0 else w
    info["rod_width_px"] = w

    # --- spurs: free end -> cluster, short
    def cluster_degree() -> dict[int, int]:
        d: dict[int, int] = {}
        for b in branches:
            if b.alive:
                for v in (b.a, b.b):
                    if v >= 0:
                        d[v] = d.get(v, 0) + 1
        return d

    spur_len = cfg.spur_w * w
    mk_arr = None if markers is None or len(markers) != 2 else np.asarray(markers, float)
    reach_mk = cfg.marker_reach_w * w

    def at_marker(v: int) -> bool:
        """The free end v (-1 - pixel) lies next to a marker: the rod's end, not a spur."""
        if mk_arr is None or v >= 0 or -1 - v >= len(P):
            return False
        d = np.linalg.norm(mk_arr - P[-1 - v], axis=1)
        return bool(d.min() <= cfg.marker_reach_w * w)

    def prune_spurs() -> int:
        n = 0
        for _ in range(4):
            deg = cluster_degree()
            removed = False
            for b in sorted(branches, key=lambda x: x.length):
                if not b.alive or b.length >= spur_len:
                    continue
                ends = (b.a, b.b)
                free = [v for v in ends if v < 0]
                at = [v for v in ends if v >= 0]
                if (len(free) == 1 and len(at) == 1 and deg.get(at[0], 0) >= 3
                        and not at_marker(free[0])):
                    b.alive = False
                    deg[at[0]] -= 1
                    n += 1
                    removed = True
            if not removed:
                break
        return n

    n_spurs = prune_spurs()

    # --- merge clusters joined by short branches (one crossing), drop tiny self-loops
    parent = list(range(len(clusters)))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    merge_len = cfg.merge_w * w
    for b in branches:
        if b.alive and b.a >= 0 and b.b >= 0 and b.length < merge_len:
            if find(b.a) != find(b.b) or b.length < 1.5 * w:
                parent[find(b.a)] = find(b.b)
                b.alive = False
    # a longer shared stub between two 3-way junctions where, at both, the two other
    # branches arrive side by side along the stub (a Y at each end): two strands crossing
    # at a shallow angle, overlapping along the stub -- one crossing, the stub is internal
    at_cluster: dict[int, list[tuple[_Branch, int]]] = {}
    for b in branches:
        if b.alive:
            for e, v in ((0, b.a), (1, b.b)):
                if v >= 0:
                    at_cluster.setdefault(find(v), []).append((b, e))
    k_near = max(1, int(round(cfg.trim_w * w / f)))
    k_far = k_near + max(2, int(round(cfg.tangent_w * w / f)))

    def arrival(b: _Branch, e: int) -> np.ndarray:
        """Unit direction of travel along b into its cluster at end e."""
        Q = P[b.px] if e == 0 else P[b.px[::-1]]
        i1 = min(k_near, len(Q) - 1)
        i2 = min(k_far, len(Q) - 1)
        d = Q[i1] - Q[i2]
        n_ = _norm(d)
        return d / n_ if n_ > 1e-9 else np.zeros(2)

    ymax = cfg.overlap_turn_rad
    for b in branches:
        if not (b.alive and b.a >= 0 and b.b >= 0 and b.length < cfg.overlap_w * w):
            continue
        ca, cb = find(b.a), find(b.b)
        if ca == cb or len(at_cluster.get(ca, ())) != 3 or len(at_cluster.get(cb, ())) != 3:
            continue
        y_shape = True
        for c, e in ((ca, 0), (cb, 1)):
            leave = -arrival(b, e)  # leaving the cluster along the stub
            others = [arrival(x, ex) for x, ex in at_cluster[c] if x is not b]
            if len(others) != 2 or any(_angle(o, leave) > ymax for o in others):
                y_shape = False
        if y_shape:
            parent[ca] = cb
            b.alive = False
            info["overlaps_merged"] = info.get("overlaps_merged", 0) + 1
    for b in branches:
        if b.a >= 0:
            b.a = find(b.a)
        if b.b >= 0:
            b.b = find(b.b)
    # --- foreign branches: much wider or thinner than the rod (a blob or a thin line
    # touching it: clutter), not part of the rod
    lo_r, hi_r = cfg.min_width_ratio, cfg.max_width_ratio
    if len(half) and (lo_r > 0 or hi_r > 0):
        ref = half_med
        cand = [b for b in branches if b.alive and b.length >= w and len(b.px) > 2]
        foreign = []
        for b in cand:
            r = _median(half[b.px[1:-1]]) / max(ref, 1e-9)
            if (hi_r > 0 and r > hi_r) or (lo_r > 0 and r < lo_r):
                foreign.append(b)
        if len(foreign) < len(cand):
            for b in foreign:
                b.alive = False
        info["foreign_removed"] = len(foreign) if len(foreign) < len(cand) else 0

    n_spurs += prune_spurs()  # merged crossings: spurs of the parts count together
    info["spurs_removed"] = n_spurs
    junction_px: dict[int, list[int]] = {}
    for cid, members in enumerate(clusters):
        junction_px.setdefault(find(cid), []).extend(members)

    alive = [b for b in branches if b.alive and len(b.px)]
    Pb = [P[b.px] for b in alive]
    # --- ports at every cluster
    trim = cfg.trim_w * w
    tan = max(3.0, cfg.tangent_w * w)
    # per branch: start/end index after trimming; ports: (branch idx, end 0/1)
    lo = [0] * len(alive)
    hi = [len(b.px) - 1 for b in alive]
    ports: dict[int, list[tuple[int, int]]] = {}
    for i, b in enumerate(alive):
        for e, v in ((0, b.a), (1, b.b)):
            if v >= 0:
                ports.setdefault(v, []).append((i, e))
    for v, plist in ports.items():
        J = P[junction_px[v]]
        extent = float(np.ptp(J, axis=0).max()) if len(J) > 1 else 0.0
        k_max = int((trim + extent) / f) + 3  # the trimmed part lies within this many px
        for i, e in plist:
            Q = Pb[i] if e == 0 else Pb[i][::-1]
            Qh = Q[:k_max]
            dmin = np.sqrt(((Qh[:, None, :] - J[None, :, :]) ** 2).sum(-1)).min(axis=1)
            far = np.flatnonzero(dmin > trim)
            k = int(far[0]) if len(far) else len(Qh) - 1
            k = min(k, (len(Q) - 1) // 2 if (alive[i].a >= 0 and alive[i].b >= 0)
                    else len(Q) - 1)
            if e == 0:
                lo[i] = max(lo[i], k)
            else:
                hi[i] = min(hi[i], len(Q) - 1 - k)
    for i in range(len(alive)):
        if hi[i] < lo[i]:
            lo[i] = hi[i] = (lo[i] + hi[i]) // 2

    def seg(i: int) -> np.ndarray:
        return Pb[i][lo[i]:hi[i] + 1]

    epd_cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, float]] = {}

    def end_point_dir(i: int, e: int) -> tuple[np.ndarray, np.ndarray, float]:
        """End point of branch i's kept part at end e, outward unit direction, and the
        skeleton step there (px per index); computed once per port (pairing, then the
        connectors)."""
        key = (i, e)
        if key not in epd_cache:
            epd_cache[key] = _end_point_dir(i, e)
        return epd_cache[key]

    def _end_point_dir(i: int, e: int) -> tuple[np.ndarray, np.ndarray, float]:
        S = seg(i)
        if e == 1:
            S = S[::-1]
        kk = max(2, int(round(tan / f)))
        if len(S) < 3 and len(Pb[i]) >= 2:
            # a stub shorter than the trimming (a rod end just beyond a crossing): its
            # direction is the chord from its far tip to the crossing
            Q = Pb[i] if e == 0 else Pb[i][::-1]
            d = Q[0] - Q[-1]
            n_ = _norm(d)
            if n_ > 1e-9:
                return S[0], d / n_, float(f)
        return S[0], _direction(S, kk), float(f)

    # pairing
    partner: dict[tuple[int, int], tuple[int, int]] = {}
    pair_cost: dict[tuple[int, int], float] = {}
    n_crossings = 0
    n_junctions = 0
    n_ambiguous = 0
    flips = frozenset(flips or ())
    for plist in ports.values():
        k = len(plist)
        if k >= 3:
            n_junctions += 1
        if k < 2:
            continue
        pts = []
        for i, e in plist:
            p, d_out, _ = end_point_dir(i, e)
            pts.append((p, d_out))  # d_out points into the crossing
        C = np.full((k, k), np.inf)
        for a in range(k):
            for b in range(a + 1, k):
                pa, da = pts[a]
                pb, db = pts[b]
                chord = pb - pa
                if _norm(chord) < 1e-6:
                    ta, tb = _angle(da, -db), 0.0
                else:
                    ta, tb = _angle(da, chord), _angle(chord, -db)
                C[a, b] = C[b, a] = ta * ta + tb * tb
        # leaving a port unpaired loses the rod beyond it: a short free stub (a spur left
        # by thinning, clutter touching the rod) costs less than a long branch, and a stub
        # ending at a marker (the rod's end) as much as a long one
        single = np.empty(k)
        for a, (i, e) in enumerate(plist):
            far_end = alive[i].b if e == 0 else alive[i].a
            value = alive[i].length if far_end < 0 and not at_marker(far_end) else np.inf
            single[a] = cfg.unpaired_cost * min(1.0, value / (cfg.unpaired_len_w * w))
        alt: list = []
        pairs = _pair_ports(C, single, cfg.max_pair_cost, alt)
        if len(pairs) >= 2:
            n_crossings += 1
        if pairs and alt and alt[0][0] < cfg.ambiguous_cost:
            # two pairings bend about as little (a shallow crossing): which one is the
            # rod's is decided by the caller (the previous frame), see ``flips``
            if n_ambiguous in flips:
                pairs = alt[0][1]
            n_ambiguous += 1
        for a, b in pairs:
            partner[plist[a]] = plist[b]
            partner[plist[b]] = plist[a]
            pair_cost[plist[a]] = pair_cost[plist[b]] = float(C[a, b])
    info["junctions"] = n_junctions
    info["crossings_resolved"] = n_crossings
    info["ambiguous_crossings"] = n_ambiguous

    # --- chains: walk branches through the pairings
    def connector(i: int, e: int, j: int, ej: int) -> np.ndarray:
        p0, d0, _ = end_point_dir(i, e)
        p1, d1, _ = end_point_dir(j, ej)
        return hermite(p0, d0, p1, -d1)

    used = [False] * len(alive)
    chains: list[tuple[list[np.ndarray], list[np.ndarray], list[float]]] = []

    def walk(i0: int, e0: int) -> tuple[list[np.ndarray], list[np.ndarray], list[float]]:
        """From branch i0 entered at its end e0, follow the pairings."""
        parts, labs, costs = [], [], []
        i, e = i0, e0
        while True:
            used[i] = True
            S = seg(i)
            if e == 1:
                S = S[::-1]
            parts.append(S)
            labs.append(np.full(len(S), SKELETON))
            out = (i, 1 - e)
            nxt = partner.get(out)
            if nxt is None or used[nxt[0]]:
                if nxt is not None and nxt[0] == i0 and nxt[1] == e0:
                    costs.append(pair_cost.get(out, 0.0))  # closed
                    parts.append(connector(out[0], out[1], *nxt))
                    labs.append(np.full(len(parts[-1]), CROSSING))
                    costs.append(-1.0)  # marker: the chain is closed
                break
            H = connector(out[0], out[1], *nxt)
            parts.append(H)
            labs.append(np.full(len(H), CROSSING))
            costs.append(pair_cost.get(out, 0.0))
            i, e = nxt
        return parts, labs, costs

    n_px = len(P)
    for i in range(len(alive)):  # chains from free ends first
        if used[i]:
            continue
        for e in (0, 1):
            if partner.get((i, e)) is None:
                parts, labs, _ = walk(i, e)
                ring = alive[i].a == alive[i].b and alive[i].a < -1 - n_px  # no node at all
                chains.append((parts, labs, ring))
                break
    n_closed = 0
    for i in range(len(alive)):  # what is left are closed chains
        if not used[i]:
            parts, labs, costs = walk(i, 0)
            closed = bool(costs and costs[-1] == -1.0)
            if closed:
                n_closed += 1
                # open at the costliest connector: rotate the parts to start after it
                costs = costs[:-1]
                cidx = list(range(1, len(parts), 2))  # connectors sit between branches
                if cidx and len(costs) == len(cidx):
                    worst = cidx[int(np.argmax(costs))]
                    parts = parts[worst + 1:] + parts[:worst]
                    labs = labs[worst + 1:] + labs[:worst]
            chains.append((parts, labs, closed))
    info["closed_chains"] = n_closed

    polys = []
    rings = []
    for parts, labs, closed in chains:
        parts = [p for p in parts if len(p)]
        lb = [x for x in labs if len(x)]
        if not parts:
            continue
        Pc = np.vstack(parts)
        Lc = np.concatenate(lb)
        rings.append(closed)
        polys.append([Pc, Lc])
    # a closed chain among other pieces (a loop whose crossing is hidden: the ends of the
    # rest of the rod point at it) opens where another chain's end comes nearest
    open_ends = [p[0][k] for p, r in zip(polys, rings, strict=True) if not r for k in (0, -1)]
    if open_ends and any(rings):
        E = np.asarray(open_ends)
        for ci, r in enumerate(rings):
            Pc, Lc = polys[ci]
            if not r or len(Pc) < 4:
                continue
            d = np.sqrt(((Pc[:, None, :] - E[None, :, :]) ** 2).sum(-1)).min(axis=1)
            k = int(np.argmin(d))
            if d[k] <= cfg.max_gap_w * w:
                if _norm(Pc[0] - Pc[-1]) < 2.0 * f:
                    Pc, Lc = Pc[:-1], Lc[:-1]  # the closing pixel repeats the first
                polys[ci] = [np.roll(Pc, -k, axis=0), np.roll(Lc, -k)]
                info["rings_opened"] = info.get("rings_opened", 0) + 1

    # --- gaps
    def length_of(Pc: np.ndarray) -> float:
        return _path_length(Pc)

    lengths = [length_of(p[0]) for p in polys]
    n_bridged, gap_px, gap_turn = 0, [], []
    if cfg.bridge_gaps and len(polys) > 1:
        kk = max(2, int(round(tan / f)))
        # a skeleton's tip hooks along the edge that cut the rod, over up to a width
        tip = int(round(cfg.trim_w * w / f))
        ends = []  # (chain, end 0/1, point, outward dir)
        for ci, (Pc, _) in enumerate(polys):
            if lengths[ci] < cfg.min_piece_w * w:
                continue
            for e, q, d in ((0, Pc[0], _direction(Pc, kk, tip)),
                            (1, Pc[-1], _direction(Pc[::-1], kk, tip))):
                # an end next to a marker and pointing at it is the rod's end at its
                # gripper: nothing lies beyond it
                if mk_arr is None or not _points_at(q, d, mk_arr, reach_mk):
                    ends.append((ci, e, q, d))
        cands = []
        for x in range(len(ends)):
            for y in range(x + 1, len(ends)):
                ca, ea, pa, da = ends[x]
                cb, eb, pb, db = ends[y]
                if ca == cb:
                    continue
                g = pb - pa
                D = _norm(g)
                if D < 1e-6:
                    ta = tb = 0.0
                else:
                    # a lateral offset within one rod width is no turn (over a short gap
                    # it would look like one)
                    lat = math.atan(w / D)
                    ta = max(0.0, _angle(da, g) - lat)
                    tb = max(0.0, _angle(db, -g) - lat)
                vis = lengths[ca] + lengths[cb]
                if D > cfg.max_gap_w * w or D > cfg.max_gap_frac * vis:
                    continue
                anti = _angle(da, -db)
                if D <= cfg.overlap_end_w * w and anti <= cfg.overlap_end_turn_rad:
                    # two ends side by side along the same direction (an occluder lying
                    # along the cable leaves a sliver of its edge beside the cut end)
                    ta = tb = 0.5 * anti
                elif ta > cfg.max_gap_turn_rad or tb > cfg.max_gap_turn_rad:
                    continue
                elif ta + tb > cfg.gap_turn_slack_rad + D * cfg.max_gap_curvature_w / w:
                    continue
                cands.append((ta * ta + tb * tb + cfg.gap_length_cost * D / w, x, y, D,
                              max(ta, tb)))

        cands = _match_gaps(cands, len(ends), cfg.gap_unpaired_cost)
        uf = list(range(len(polys)))

        def root(x: int) -> int:
            while uf[x] != x:
                uf[x] = uf[uf[x]]
                x = uf[x]
            return x

        link: dict[tuple[int, int], tuple[int, int, float]] = {}
        for _, x, y, D, turn in cands:
            ca, ea = ends[x][0], ends[x][1]
            cb, eb = ends[y][0], ends[y][1]
            if (ca, ea) in link or (cb, eb) in link or root(ca) == root(cb):
                continue
            uf[root(ca)] = root(cb)
            link[(ca, ea)] = (cb, eb, D)
            link[(cb, eb)] = (ca, ea, D)
            gap_turn.append(turn)
        # assemble the linked groups into single polylines
        if link:
            new_polys, new_len, seen = [], [], set()
            for ci in range(len(polys)):
                if ci in seen:
                    continue
                # find a group end: walk to a chain end without a link
                cur, ent = ci, 0
                visited = {ci}
                while (cur, ent) in link:
                    nc, ne, _ = link[(cur, ent)]
                    if nc in visited:
                        break
                    visited.add(nc)
                    cur, ent = nc, 1 - ne
                # cur is a group end; its end ``ent`` is free: walk from there
                parts, labs = [], []
                c, e = cur, ent
                total = 0.0
                while True:
                    seen.add(c)
                    Pc, Lc = polys[c]
                    if e == 1:
                        Pc, Lc = Pc[::-1], Lc[::-1]
                    if parts:
                        d_end = _direction(parts[-1][::-1], kk, tip)  # travel direction
                        d_next = _direction(Pc, kk, tip)  # outward at the next entry
                        H = hermite(parts[-1][-1], d_end, Pc[0], -d_next)
                        parts.append(H)
                        labs.append(np.full(len(H), INTERPOLATED))
                    parts.append(Pc)
                    labs.append(Lc)
                    total += lengths[c]
                    nxt = link.get((c, 1 - e))
                    if nxt is None:
                        break
                    n_bridged += 1
                    gap_px.append(float(nxt[2]))
                    c, e = nxt[0], nxt[1]
                    if c in seen:
                        break
                new_polys.append([np.vstack(parts), np.concatenate(labs)])
                new_len.append(total)
            polys, lengths = new_polys, new_len
    info["gaps_bridged"] = n_bridged
    info["gap_px"] = gap_px
    info["gap_turn_rad"] = gap_turn  # per bridge, the larger of the two end turns

    # --- choose the route
    if not polys:
        raise ValueError("route: no skeleton path")
    choice = int(np.argmax(lengths))
    if markers is not None and len(markers) == 2 and len(polys) > 1:
        reach = cfg.marker_reach_w * w
        best = None
        for ci, (Pc, _) in enumerate(polys):
            if lengths[ci] < cfg.min_piece_w * w:
                continue
            a, b = Pc[0], Pc[-1]
            d = min(_norm(a - markers[0]) + _norm(b - markers[1]),
                    _norm(a - markers[1]) + _norm(b - markers[0]))
            if d <= 2 * reach and (best is None or (d, -lengths[ci]) < best[0]):
                best = ((d, -lengths[ci]), ci)
        if best is not None:
            choice = best[1]
    n_spliced = 0
    if cfg.bridge_gaps and cfg.splice and len(polys) > 1:
        polys, lengths, choice, n_spliced = _splice(polys, lengths, choice, cfg, w, f,
                                                    gap_px, gap_turn)
        info["gaps_bridged"] = n_bridged + 2 * n_spliced
    info["pieces_spliced"] = n_spliced
    Pc, Lc = polys[choice]
    info["route_chains"] = len(polys)
    info["route_dropped_px"] = float(sum(lengths) - lengths[choice])
    info["interpolated_px"] = float(np.count_nonzero(Lc == INTERPOLATED)) * 1.0
    skel = np.vstack(Pb) if Pb else np.zeros((0, 2))
    if mk_arr is not None and len(skel):
        # with markers, pieces the route does not touch are not counted as rod (clutter
        # the mask step kept); without markers (a mask of the cable) every piece is rod
        from .mask import label_components

        n_lab, lab = label_components(small.view(np.uint8) if small.flags.c_contiguous
                                      else small.astype(np.uint8))
        if n_lab > 2:
            def labels_at(Q: np.ndarray) -> np.ndarray:
                g = np.round((Q - off) / f).astype(int)
                g[:, 0] = np.clip(g[:, 0], 0, lab.shape[1] - 1)
                g[:, 1] = np.clip(g[:, 1], 0, lab.shape[0] - 1)
                return lab[g[:, 1], g[:, 0]]

            on = labels_at(Pc[Lc != INTERPOLATED]) if np.any(Lc != INTERPOLATED) else []
            touched = np.setdiff1d(np.unique(on), [0])
            skel = skel[np.isin(labels_at(skel), touched)]
    return Route(Pc, Lc, w, info, skeleton=skel)
