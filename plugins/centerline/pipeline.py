"""The extraction pipeline shared by every centerline extractor (Sec. 5.1).

``extract(image)`` = ``mask.prepare`` (markers, ROI, rod mask, components; a binary mask
skips the segmentation) -> the extractor's own curve step (``_curve``: SOM nodes, k-means
centres or a skeleton path, ordered into a polyline; a rod split into several pieces, e.g.
by an occluder, gets one curve per piece, joined end to end from the first marker:
``ordering.join_chains``) -> regularisation (no back-and-forth steps; k-means chains are
also lightly smoothed: ``ordering.regularize``) -> end extension (clustering leaves the end
nodes inside the rod: ``ordering.extend_ends``) -> orientation -> ``n_points`` equidistant
points (u, v).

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
one), ``n_crossings`` (self-crossings of the output chain), ``self_crossing`` (either of
the two), plus extractor-specific keys.
``warnings_`` counts calls that saw a self-crossing rod.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rodexp.interfaces import ObservationError, Plugin

from . import ordering
from .mask import MaskConfig, Prepared, mask_loops, prepare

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


def subsample(X: np.ndarray, max_n: int) -> np.ndarray:
    """Deterministic stride subsample of the (raster-ordered) pixels to at most ``max_n``."""
    if len(X) <= max_n:
        return X
    step = int(np.ceil(len(X) / max_n))
    return X[::step]


class BaseExtractor(Plugin):
    """Shared pipeline; subclasses implement ``_curve(pixels, prep, info) -> (K, 2)``, an
    ordered polyline through the rod in frame pixels."""

    Config = ExtractorConfig
    smooth_chain = True  # regularize: smooth the chain too (cluster centres zigzag)

    def __init__(self, cfg: Any = None, **params: Any) -> None:
        super().__init__(cfg, **params)
        self.cfg.validate()
        self.last_info_: dict[str, Any] = {}
        self.warnings_ = 0

    def _curve(self, X: np.ndarray, prep: Any, info: dict,
               frac: float = 1.0) -> np.ndarray:  # pragma: no cover
        """Ordered polyline (K, 2) through the pixels X (subsample of ``prep.pixels``);
        ``frac``: this piece's share of the rod's pixels (scale node counts by it)."""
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
        """Forget state carried between frames (tracking)."""

    def extract(self, image: Any, reference_px: Any = None) -> np.ndarray:
        """(n_points, 2) float pixels (u, v), ordered end to end, equidistant in arc length.

        image: binary mask (H, W) or BGR frame (H, W, 3). Raises ObservationError for an
        unusable input or a rod mask with fewer than ``min_mask_pixels`` pixels."""
        cfg = self.cfg
        t0 = time.perf_counter()
        prep = prepare(image, cfg.mask)
        info: dict[str, Any] = dict(prep.info)
        n_px = len(prep.pixels)
        info["n_mask_pixels"] = int(n_px)
        if n_px < cfg.min_mask_pixels:
            self.last_info_ = info
            raise ObservationError(
                f"rod mask has {n_px} pixels; need at least {cfg.min_mask_pixels}"
            )
        t1 = time.perf_counter()
        pieces = self._pieces(prep)
        info["pieces"] = len(pieces)
        if len(pieces) == 1:
            X = subsample(prep.pixels, cfg.max_pixels)
            curve = np.asarray(self._curve(X, prep, info), dtype=float)
        else:
            # one curve per piece (the rod split by an occluder), joined end to end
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
            curve = ordering.join_chains(chains, start, end)
        t2 = time.perf_counter()
        if len(curve) < 2 or not np.all(np.isfinite(curve)):
            raise ObservationError(f"{type(self).__name__}: no usable curve in the rod mask "
                                   f"({n_px} pixels)")
        if cfg.regularize:
            curve = ordering.regularize(curve, smooth=self.smooth_chain)
        length = float(ordering.arc_length(curve)[-1])
        half_w = 0.5 * n_px / max(length, 1.0)
        info["rod_width_px"] = 2.0 * half_w
        if cfg.extend_ends:
            spacing = length / max(len(curve) - 1, 1)
            curve = ordering.extend_ends(curve, prep.pixels, half_w,
                                         reach=spacing + 2.0 * half_w + 3.0)
        ref = self._reference(curve, prep.markers, reference_px)
        curve = ordering.orient(curve, ref)
        c = ordering.resample(curve, cfg.n_points)
        info["reference_px"] = [float(ref[0]), float(ref[1])]
        info["loops_found"] = int(info.get("loops_found",
                                           mask_loops(prep.mask, cfg.min_loop_px)))
        info["n_crossings"] = ordering.self_crossings(c)
        info["self_crossing"] = bool(info["loops_found"] > 0 or info["n_crossings"] > 0)
        if info["self_crossing"]:
            self.warnings_ += 1
        info["mask_ms"] = 1e3 * (t1 - t0)
        info["curve_ms"] = 1e3 * (t2 - t1)
        info["ms"] = 1e3 * (time.perf_counter() - t0)
        self.last_info_ = info
        return c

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
