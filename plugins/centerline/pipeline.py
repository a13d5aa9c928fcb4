"""The extraction pipeline shared by every centerline extractor (Sec. 5.1).

``extract(image)`` = ``mask.prepare`` (markers, ROI, rod mask, components; a binary mask
skips the segmentation) -> the rod's **route** (``route.route``: skeleton graph, walked
straight through every self-crossing by minimal bending, gaps bridged where the two ends
line up; one ordered path through the whole rod, loops included) -> the extractor's own
curve step (``_curve``: the route itself, smoothed (thinning); SOM nodes or k-means centres
started on the route and kept in its order) -> regularisation (no back-and-forth steps;
k-means chains are also lightly smoothed: ``ordering.regularize``) -> end extension
(clustering leaves the end nodes inside the rod: ``ordering.extend_ends``) -> orientation
-> ``n_points`` equidistant points (u, v) -> **plausibility checks**
(``plausibility.py``: mask coverage, points off the mask, end points at the markers, and
the configured expected length; an implausible centerline raises ``ObservationError``).

The paper-faithful variants that do not use the route (``som`` with ``init: mst | line |
auto``, ``kmeans`` with ``init: spread | k-means++``, ``thinning`` with ``traversal:
longest``) run their curve step per connected piece of the mask and join the pieces end to
end from the first marker (``ordering.join_chains``), as before.

In the servo loop, ``observe(image, info, previous)`` is the entry point
(``rodexp.loop.centerline_of`` calls it): the first end is the one nearest
``info["reference_px"]`` (where gripper 0's marker is), the ends never swap between frames
(a result matching ``previous`` better reversed is reversed), the markers for the end check
are ``info["markers_px"]`` when the backend knows them, and two more checks apply: the jump
from ``previous`` and the length against the expected length, learned from the first
``plausibility.learn_frames`` plausible frames (``reset()`` forgets it).

Which end comes first (``order_from``):

* with two markers (BGR input): the first marker is the one picked by the rule from the two
  marker centroids -- ``left`` (smaller u, the default), ``right``, ``top`` (smaller v),
  ``bottom``, or ``point`` (nearest to ``order_from_px``, e.g. the approximate image
  position of gripper 0 known from the robot's kinematics); the curve starts at its end
  nearest that marker. With the sim camera marker k sits next to end k.
* without markers (mask input, or markers not found): the same rule picks a curve end
  directly (``left``: the end with the smaller u).
* ``extract(image, reference_px=(u, v))`` overrides both: the curve starts at the end
  nearest ``reference_px``.

Diagnostics of the last call are in ``last_info_``: ``n_mask_pixels``, ``ms`` (whole call),
``mask_ms``, ``curve_ms``, ``markers_found``, ``loops_found`` (holes of at least
``min_loop_px`` pixels in the rod mask: each closed loop of a self-crossing rod encloses
one), ``n_crossings`` (self-crossings of the output chain: a path through a loop crosses
itself once per loop), ``self_crossing`` (either of the two), the route's
``crossings_resolved``, ``gaps_bridged`` (a splice's two bridges included), ``gap_px``,
``pieces_spliced`` (pieces spliced into the route: loops whose crossing is hidden) and
``route_dropped_px``,
``interpolated`` ((N,) bool: output points off the rod mask, i.e. on a bridged gap),
``plausibility`` (the measured values) and ``implausible`` (the reason, when rejected),
plus extractor-specific keys. ``warnings_`` counts calls that saw a self-crossing rod.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rodexp.interfaces import ObservationError, Plugin

from . import ordering
from .mask import MaskConfig, Prepared, mask_loops, offset_pixels, prepare
from .plausibility import PlausibilityConfig, check, learned_length, measure
from .route import Route, RouteConfig, route

__all__ = ["BaseExtractor", "ExtractorConfig"]


@dataclass
class ExtractorConfig:
    """Settings every extractor shares (pixels)."""

    n_points: int = 50
    min_mask_pixels: int = 20
    max_pixels: int = 2000  # pixels used by the curve step (stride subsample of the mask)
    order_from: str = "left"  # left | right | top | bottom | point
    order_from_px: list[float] | None = None
    regularize: bool = True  # drop back-and-forth steps of the chain, light smoothing
    extend_ends: bool = True
    min_loop_px: int = 50  # holes of the rod mask smaller than this are noise, not rod loops
    mask: MaskConfig = field(default_factory=MaskConfig)
    route: RouteConfig = field(default_factory=RouteConfig)
    plausibility: PlausibilityConfig = field(default_factory=PlausibilityConfig)

    def validate(self) -> None:
        if self.n_points < 2:
            raise ValueError(f"n_points must be >= 2, got {self.n_points}")
        if self.min_mask_pixels < 2:
            raise ValueError(f"min_mask_pixels must be >= 2, got {self.min_mask_pixels}")
        if self.max_pixels < 10:
            raise ValueError(f"max_pixels must be >= 10, got {self.max_pixels}")
        if self.order_from not in ("left", "right", "top", "bottom", "point"):
            raise ValueError(
                f"order_from {self.order_from!r} not in (left, right, top, bottom, point)"
            )
        if self.order_from == "point" and (self.order_from_px is None
                                           or len(self.order_from_px) != 2):
            raise ValueError("order_from='point' needs order_from_px = [u, v]")
        self.mask.validate()
        self.route.validate()
        self.plausibility.validate()


def subsample(X: np.ndarray, max_n: int) -> np.ndarray:
    """Deterministic stride subsample of the (raster-ordered) pixels to at most ``max_n``."""
    if len(X) <= max_n:
        return X
    step = int(np.ceil(len(X) / max_n))
    return X[::step]


class BaseExtractor(Plugin):
    """Shared pipeline; subclasses implement ``_curve(X, prep, info, frac, rt) -> (K, 2)``,
    an ordered polyline through the rod in frame pixels (``rt``: the rod's route, or None
    for a variant that does not use it), and ``uses_route``."""

    Config = ExtractorConfig
    smooth_chain = True  # regularize: smooth the chain too (cluster centres zigzag)

    def __init__(self, cfg: Any = None, **params: Any) -> None:
        super().__init__(cfg, **params)
        self.cfg.validate()
        self.last_info_: dict[str, Any] = {}
        self.warnings_ = 0
        self.lengths_: list[float] = []  # lengths of the plausible frames seen by observe()
        self.bad_in_row_ = 0  # frames observe() rejected since the last good one

    @property
    def uses_route(self) -> bool:
        """True when the curve step starts from the rod's route (the default of every
        built-in extractor)."""
        return True

    def _curve(self, X: np.ndarray, prep: Any, info: dict, frac: float = 1.0,
               rt: Route | None = None) -> np.ndarray:  # pragma: no cover
        """Ordered polyline (K, 2) through the pixels X (subsample of ``prep.pixels``);
        ``frac``: this piece's share of the rod's pixels (scale node counts by it); ``rt``:
        the route (frame pixels) when ``uses_route``."""
        raise NotImplementedError

    def _pieces(self, prep: Any) -> list:
        """The kept mask split into its connected pieces of >= ``min_mask_pixels`` pixels
        (largest first); [prep] when it is one piece."""
        import cv2

        if prep.info.get("n_components_kept", 1) <= 1:
            return [prep]
        n, labels, stats, _ = cv2.connectedComponentsWithStats(
            prep.mask.astype(np.uint8), connectivity=8)
        areas = stats[1:, cv2.CC_STAT_AREA]
        big = [i + 1 for i in np.argsort(-areas) if areas[i] >= self.cfg.min_mask_pixels]
        if len(big) <= 1:
            return [prep]
        out = []
        for k in big:
            m = labels == k
            vv, uu = np.nonzero(m)
            pix = np.column_stack([uu + prep.offset[0], vv + prep.offset[1]]).astype(float)
            out.append(Prepared(m, prep.offset, pix, None, prep.info))  # markers: whole rod only
        return out

    def reset(self) -> None:
        """Forget state carried between frames (tracking, the learned rod length)."""
        self.lengths_ = []
        self.bad_in_row_ = 0

    def extract(self, image: Any, reference_px: Any = None) -> np.ndarray:
        """(n_points, 2) float pixels (u, v), ordered end to end, equidistant in arc length.

        image: binary mask (H, W) or BGR frame (H, W, 3). Raises ObservationError for an
        unusable input, a rod mask with fewer than ``min_mask_pixels`` pixels, or an
        implausible centerline (``plausibility``; the markers found in the frame are used
        for the end check)."""
        c, ctx = self._extract(image, reference_px)
        self._check(c, ctx, None, None, learn=False)
        return c

    def observe(self, image: Any, info: dict | None = None,
                previous: np.ndarray | None = None) -> np.ndarray:
        """The servo loop's entry point: ``extract`` with ``info["reference_px"]`` (first
        end), the ends kept from ``previous`` (never swapped), and every plausibility
        check: the markers ``info["markers_px"]`` (else those found), the jump from
        ``previous`` and the expected length: ``info["rod_length_px"]`` when the backend
        knows it, else ``plausibility.expected_length_px``, else learned. Plausible
        lengths are remembered for learning. The jump is not checked on the frame after a
        bad one: ``previous`` (the last good centerline) may be stale by then, and a stale
        reference would reject every frame that follows."""
        info = info or {}
        ref = info.get("reference_px")
        try:
            c, ctx = self._extract(image, ref)
            if previous is not None and np.shape(previous) == c.shape:
                c, ctx = self._closest_to(previous, c, ctx, image, ref)
                if np.linalg.norm(c[::-1] - previous) < np.linalg.norm(c - previous):
                    c = c[::-1].copy()
                    self.last_info_["reversed_to_previous"] = True
            mk = info.get("markers_px")
            self._check(c, ctx, None if mk is None else np.asarray(mk, float),
                        previous if self.bad_in_row_ == 0 else None,
                        learn=True, given_length=info.get("rod_length_px"))
        except ObservationError:
            self.bad_in_row_ += 1
            raise
        self.bad_in_row_ = 0
        return c

    def _closest_to(self, previous: np.ndarray, c: np.ndarray, ctx: dict, image: Any,
                    ref: Any) -> tuple[np.ndarray, dict]:
        """At ambiguous crossings (two pairings that bend about as little), the pairing
        whose centerline is nearest ``previous`` (either orientation), when it is clearly
        nearer (by 30 %) than the least-bending one: the rod does not jump between frames,
        so neither does its parameterisation. Up to 3 ambiguous crossings (8
        alternatives); each is one more extraction of this frame."""
        import itertools

        n_amb = int(self.last_info_.get("ambiguous_crossings", 0))
        if n_amb == 0:
            return c, ctx

        def dist(x: np.ndarray) -> float:
            return float(min(np.linalg.norm(x - previous), np.linalg.norm(x[::-1] - previous)))

        first = best = (dist(c), c, ctx, self.last_info_)
        d0 = first[0]
        n_warn = self.warnings_
        for r in range(1, min(n_amb, 3) + 1):
            for flips in itertools.combinations(range(min(n_amb, 3)), r):
                c2, ctx2 = self._extract(image, ref, frozenset(flips))
                d2 = dist(c2)
                if d2 < best[0]:
                    best = (d2, c2, ctx2, self.last_info_)
        if best[0] > 0.7 * d0:
            # not clearly nearer (a loop just forming, where no pairing resembles the frame
            # before): the least-bending pairing stands
            best = first
        _, c, ctx, self.last_info_ = best
        self.warnings_ = n_warn  # one frame, however many extractions
        self.last_info_["crossing_pairing_from_previous"] = best is not first
        return c, ctx

    def _check(self, c: np.ndarray, ctx: dict, markers, previous, learn: bool,
               given_length: float | None = None) -> None:
        pc = self.cfg.plausibility
        info = self.last_info_
        exp = learned_length(self.lengths_, pc) if learn else float(pc.expected_length_px)
        if given_length:
            exp = float(given_length)
        mk = markers if markers is not None else ctx["markers"]
        ms = measure(c, ctx["mask"], ctx["offset"], ctx["width"], mk, previous, exp,
                     ctx["skeleton"])
        info["interpolated"] = ms.pop("off_mask")
        info["plausibility"] = ms
        if not pc.enabled:
            return
        try:
            check(ms, pc, f"{type(self).__name__}: ")
        except ObservationError as exc:
            info["implausible"] = str(exc)
            raise
        if learn and pc.expected_length_px <= 0 and len(self.lengths_) < pc.learn_frames:
            self.lengths_.append(ms["length_px"])

    def _extract(self, image: Any, reference_px: Any = None,
                 flips: frozenset = frozenset()) -> tuple[np.ndarray, dict]:
        cfg = self.cfg
        t0 = time.perf_counter()
        prep = prepare(image, cfg.mask,
                       cfg.route.min_component_frac if self.uses_route else None)
        info: dict[str, Any] = dict(prep.info)
        self.last_info_ = info
        n_px = prep.n_pixels
        info["n_mask_pixels"] = int(n_px)
        if n_px < cfg.min_mask_pixels:
            raise ObservationError(
                f"rod mask has {n_px} pixels; need at least {cfg.min_mask_pixels}"
            )
        t1 = time.perf_counter()
        rt = None
        if self.uses_route:
            rt = self._route(prep, info, flips)
            X = subsample(rt.pixels, cfg.max_pixels)
            curve = np.asarray(self._curve(X, prep, info, 1.0, rt), dtype=float)
        else:
            curve = self._curve_by_pieces(prep, info, reference_px)
        t2 = time.perf_counter()
        if len(curve) < 2 or not np.all(np.isfinite(curve)):
            raise ObservationError(f"{type(self).__name__}: no usable curve in the rod mask "
                                   f"({n_px} pixels)")
        if cfg.regularize:
            curve = ordering.regularize(curve, smooth=self.smooth_chain)
        length = float(ordering.arc_length(curve)[-1])
        on_rod = len(rt.pixels) if rt is not None else n_px
        half_w = 0.5 * on_rod / max(length, 1.0)
        if rt is not None:
            half_w = 0.5 * rt.width
        info["rod_width_px"] = 2.0 * half_w
        if cfg.extend_ends:
            spacing = length / max(len(curve) - 1, 1)
            pix = rt.pixels if rt is not None else prep.pixels
            curve = ordering.extend_ends(curve, pix, half_w,
                                         reach=spacing + 2.0 * half_w + 3.0,
                                         raster=True)  # both from cv2.findNonZero
        ref = self._reference(curve, prep.markers, reference_px)
        curve = ordering.orient(curve, ref)
        c = ordering.resample(curve, cfg.n_points)
        info["reference_px"] = [float(ref[0]), float(ref[1])]
        if "loops_found" not in info:
            info["loops_found"] = mask_loops(prep.mask, cfg.min_loop_px)
        info["loops_found"] = int(info["loops_found"])
        # self-crossings of the output (on at most 64 points: O(N^2) segment pairs)
        info["n_crossings"] = ordering.self_crossings(
            c if len(c) <= 64 else ordering.resample(c, 64))
        info["self_crossing"] = bool(info["loops_found"] > 0 or info["n_crossings"] > 0)
        if info["self_crossing"]:
            self.warnings_ += 1
        info["mask_ms"] = 1e3 * (t1 - t0)
        info["curve_ms"] = 1e3 * (t2 - t1)
        info["ms"] = 1e3 * (time.perf_counter() - t0)
        ctx = {"mask": prep.mask, "offset": prep.offset, "width": 2.0 * half_w,
               "markers": prep.markers,
               "skeleton": None if rt is None else rt.skeleton}
        return c, ctx

    def _route(self, prep: Prepared, info: dict, flips: frozenset = frozenset()) -> Route:
        """The rod's route in frame pixels, with ``rt.pixels``: the mask's pixels along it
        (within w / 2 + 2 px)."""
        import cv2

        cfg = self.cfg
        off = np.asarray(prep.offset, dtype=float)
        mk = None if prep.markers is None else np.asarray(prep.markers, float) - off
        try:
            rt = route(prep.mask, cfg.route, cfg.min_loop_px, mk, flips=flips)
        except ValueError as exc:
            raise ObservationError(f"{type(self).__name__}: {exc}") from exc
        info.update(rt.info)
        rt.points = rt.points + off
        rt.skeleton = rt.skeleton + off
        m8 = prep.mask.view(np.uint8) if prep.mask.flags.c_contiguous \
            else prep.mask.astype(np.uint8)
        # the rod's pixels: within w / 2 + 2 px of the route (blobs on the rod, clutter
        # touching it and pieces the route left out would pull nodes and centres away)
        # (drawn on a grid coarser by fd for a wide rod, looked up at every pixel)
        fd = max(1, int(rt.width // 4))
        h, w = m8.shape
        band = np.zeros((h // fd + 2, w // fd + 2), np.uint8)
        pts = np.round((rt.points - off + 0.5) / fd * 4).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(band, [pts], False, 1, max(1, int(round((rt.width + 4) / fd))),
                      cv2.LINE_8, 2)
        # a pixel p lies in band cell floor(p / fd): the band at full size (nearest) AND the
        # mask, read in raster order -- the same pixels, in the same order, as looking up
        # every mask pixel's cell, at a fraction of the cost
        if fd > 1:
            band = cv2.resize(band, (band.shape[1] * fd, band.shape[0] * fd),
                              interpolation=cv2.INTER_NEAREST)
        sel = cv2.findNonZero(cv2.bitwise_and(m8, band[:h, :w]))
        rt.pixels = offset_pixels(sel, off) if sel is not None else prep.pixels
        return rt

    def _curve_by_pieces(self, prep: Prepared, info: dict, reference_px) -> np.ndarray:
        """The variants without the route: one curve per connected piece of the mask,
        joined end to end (``ordering.join_chains``)."""
        cfg = self.cfg
        n_px = len(prep.pixels)
        pieces = self._pieces(prep)
        info["pieces"] = len(pieces)
        if len(pieces) == 1:
            X = subsample(prep.pixels, cfg.max_pixels)
            return np.asarray(self._curve(X, prep, info), dtype=float)
        chains = []
        for piece in pieces:
            frac = len(piece.pixels) / n_px
            X = subsample(piece.pixels, max(int(cfg.max_pixels * frac), 10))
            ch = np.asarray(self._curve(X, piece, info, frac), dtype=float)
            if cfg.extend_ends and len(ch) >= 3:
                ln = max(float(ordering.arc_length(ch)[-1]), 1.0)
                hw = 0.5 * len(piece.pixels) / ln
                ch = ordering.extend_ends(ch, piece.pixels, hw,
                                          reach=ln / (len(ch) - 1) + 2.0 * hw + 3.0)
            chains.append(ch)
        start = end = None
        if reference_px is not None or prep.markers is not None:
            start = self._reference(chains[0], prep.markers, reference_px)
        if prep.markers is not None:
            # the other marker is where the rod's far end is
            far = np.argmax(np.linalg.norm(prep.markers - start, axis=1))
            end = prep.markers[far]
        return ordering.join_chains(chains, start, end)

    def _reference(self, curve: np.ndarray, markers, reference_px) -> np.ndarray:
        cfg = self.cfg
        if reference_px is not None:
            return np.asarray(reference_px, dtype=float).reshape(2)
        if markers is not None and len(markers) == 2:
            if cfg.order_from == "point":
                p = np.asarray(cfg.order_from_px, dtype=float)
                return markers[int(np.argmin(np.linalg.norm(markers - p, axis=1)))]
            return ordering.reference_point(markers, cfg.order_from)
        return ordering.reference_point(curve, cfg.order_from, cfg.order_from_px)
