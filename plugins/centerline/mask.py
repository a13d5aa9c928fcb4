"""From a frame to the rod's pixels: red markers, ROI, rod mask, relevant components (Sec. 5.1).

Steps for a BGR frame (H, W, 3):

1. **Markers.** HSV segmentation of red (hue <= ``marker_hue_max`` or >= ``marker_hue_min``,
   saturation >= ``marker_sat_min``, value >= ``marker_val_min``); the centroids of the two
   largest red blobs of at least ``min_marker_area_px`` pixels are the marker points. Which
   marker is "first" is decided by the extractor's ``order_from`` rule (pipeline.py).
2. **ROI.** The markers' bounding box, grown by ``roi_margin_px`` + ``roi_margin_rel`` x the
   marker distance (``roi: false`` or fewer than two markers: the whole frame). If the rod's
   pixels then touch an ROI edge that is not an image edge, the rod leaves the ROI (an arch
   bulging away from the grippers): the mask is recomputed on the whole frame, with the
   threshold found in the first ROI.
3. **Rod mask.** ``rod: dark`` (default; a dark rod on a light background): HSV value V
   below the threshold; ``bright``: above it (light rod, dark background); ``hsv``: inside
   ``[rod_hsv_low, rod_hsv_high]``. The threshold (``threshold_mode``): ``adaptive``
   (default) the local mean of V over ``adaptive_block_px`` minus ``adaptive_c`` (plus for
   ``bright``) -- robust to uneven lighting and gain -- and, in absolute terms, V <=
   ``value_limit`` (``bright``: >=), so light-coloured lines crossing a dark rod do not join
   it; ``otsu`` Otsu's threshold of V in the ROI (fails on a lighting gradient when the rod
   covers only ~1 % of the ROI: it splits the background); ``fixed`` ``threshold``.
   Red (marker) pixels are removed (``exclude_red``). Then a morphological opening with an
   elliptic ``open_kernel_px`` kernel (0: none) removes specks.
4. **Components** (8-connected). ``components: auto``: with two markers, exactly the
   components that come within ``marker_reach_px`` of a marker (the rod touches its grippers;
   dark clutter elsewhere is dropped; a rod split once by an occluder keeps both pieces, a
   piece touching neither marker is lost), except those less than ``min_width_frac`` as
   thick as the thickest of them (a thin dark line passing a marker). Without markers (or
   none near them): the largest component plus every other one of at least
   ``min_component_frac`` x its size (a rod split by an occluder stays whole; a small second
   blob is dropped).
   ``largest``: the largest only; ``all``: every component of >= ``min_component_px``.

A binary mask (H, W) input (bool, or uint8 with nonzero = rod) skips steps 1-3; step 4 runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rodexp.interfaces import ObservationError

__all__ = ["MaskConfig", "Prepared", "find_markers", "prepare", "select_components"]


@dataclass
class MaskConfig:
    """Segmentation settings (pixels, OpenCV HSV ranges: H in [0, 180), S and V in [0, 256))."""

    rod: str = "dark"  # dark | bright | hsv
    threshold_mode: str = "adaptive"  # adaptive | otsu | fixed (on the HSV value V)
    threshold: int = 128  # fixed only
    adaptive_block_px: int = 51  # adaptive: rod pixel if V < local mean - adaptive_c (dark)
    adaptive_c: float = 30.0
    value_limit: int = 140  # and V <= this (dark) / V >= this (bright); 0 (dark) / 255: off
    rod_hsv_low: list[int] = field(default_factory=lambda: [0, 0, 0])
    rod_hsv_high: list[int] = field(default_factory=lambda: [180, 255, 90])
    exclude_red: bool = True
    open_kernel_px: int = 3
    marker_hue_max: int = 10
    marker_hue_min: int = 170
    marker_sat_min: int = 100
    marker_val_min: int = 60
    min_marker_area_px: int = 8
    marker_downsample: int = 4  # markers are searched on a frame subsampled by this factor
    roi: bool = True
    roi_margin_px: int = 40
    roi_margin_rel: float = 0.25
    components: str = "auto"  # auto | largest | all
    min_component_frac: float = 0.25
    min_component_px: int = 5
    marker_reach_px: float = 25.0
    min_width_frac: float = 0.6  # near-marker components thinner than this x the rod: dropped

    def validate(self) -> None:
        if self.rod not in ("dark", "bright", "hsv"):
            raise ValueError(f"mask.rod {self.rod!r} not in ('dark', 'bright', 'hsv')")
        if self.components not in ("auto", "largest", "all"):
            raise ValueError(
                f"mask.components {self.components!r} not in ('auto', 'largest', 'all')"
            )
        if self.threshold_mode not in ("adaptive", "otsu", "fixed"):
            raise ValueError(f"mask.threshold_mode {self.threshold_mode!r} not in "
                             "('adaptive', 'otsu', 'fixed')")
        if not 0 <= self.threshold <= 255:
            raise ValueError(f"mask.threshold must be in [0, 255], got {self.threshold}")
        if self.adaptive_block_px < 3 or self.adaptive_block_px % 2 == 0:
            raise ValueError(f"mask.adaptive_block_px must be odd and >= 3, got "
                             f"{self.adaptive_block_px}")
        if len(self.rod_hsv_low) != 3 or len(self.rod_hsv_high) != 3:
            raise ValueError("mask.rod_hsv_low / rod_hsv_high must have 3 values (H, S, V)")


class Prepared:
    """The rod's pixels and what was found on the way.

    mask: (h, w) bool rod mask of the ROI; offset: (u0, v0) of the ROI's top-left corner in
    the frame; pixels: (M, 2) float (u, v) frame coordinates of the mask's pixels, in
    raster order (None when made: computed from the mask on first use -- the route's
    extractors read only the pixels along the route, a list of every mask pixel costs
    about 0.4 ms on a photograph); n_pixels: M; markers: (2, 2) marker centroids (u, v)
    in the frame, or None; info: diagnostics.
    """

    __slots__ = ("_pixels", "info", "markers", "mask", "offset")

    def __init__(self, mask: np.ndarray, offset: tuple[int, int], pixels: np.ndarray | None,
                 markers: np.ndarray | None, info: dict[str, Any]) -> None:
        self.mask = mask
        self.offset = offset
        self._pixels = pixels
        self.markers = markers
        self.info = info

    @property
    def pixels(self) -> np.ndarray:
        if self._pixels is None:
            self._pixels = _pixels(self.mask, self.offset)
        return self._pixels

    @property
    def n_pixels(self) -> int:
        if self._pixels is not None:
            return len(self._pixels)
        import cv2

        m = self.mask
        m8 = m.view(np.uint8) if m.dtype == bool and m.flags.c_contiguous \
            else (m != 0).astype(np.uint8)
        return int(cv2.countNonZero(m8))


def _as_input(image: Any) -> tuple[np.ndarray, bool]:
    a = np.asarray(image)
    if a.ndim == 2:
        if a.size == 0:
            raise ObservationError("empty image (0 pixels)")
        return a, True
    if a.ndim == 3 and a.shape[2] == 3:
        if a.size == 0:
            raise ObservationError("empty image (0 pixels)")
        if a.dtype != np.uint8:
            if not np.all(np.isfinite(a)):
                raise ObservationError("BGR frame contains NaN or inf")
            a = np.clip(a, 0, 255).astype(np.uint8)
        return np.ascontiguousarray(a), False
    raise ObservationError(
        f"image must be a binary mask (H, W) or a BGR frame (H, W, 3); got shape {a.shape}"
    )


def _red(hsv: np.ndarray, cfg: MaskConfig) -> np.ndarray:
    import cv2

    lo1 = np.array([0, cfg.marker_sat_min, cfg.marker_val_min], np.uint8)
    hi1 = np.array([cfg.marker_hue_max, 255, 255], np.uint8)
    lo2 = np.array([cfg.marker_hue_min, cfg.marker_sat_min, cfg.marker_val_min], np.uint8)
    hi2 = np.array([180, 255, 255], np.uint8)
    return cv2.bitwise_or(cv2.inRange(hsv, lo1, hi1), cv2.inRange(hsv, lo2, hi2))


def find_markers(image: np.ndarray, cfg: MaskConfig) -> np.ndarray:
    """Centroids (k, 2) (u, v) of the (at most two) largest red blobs of the BGR ``image``,
    largest first.

    For speed the blobs are found on the frame subsampled by ``marker_downsample`` (f,
    nearest pixel); the centroids are mapped back to full resolution (to within about f / 2
    px: markers only place the ROI and pick the first end, so that is plenty). A marker must
    be at least about 2 f px across to be seen."""
    import cv2

    f = max(1, int(cfg.marker_downsample))
    H, W = image.shape[:2]
    small = image
    if f > 1 and H >= 2 * f and W >= 2 * f:
        # INTER_NEAREST picks pixel (f i, f j) for an exact factor: the slice
        # image[::f, ::f], at a fifth of the cost of copying that strided slice
        small = cv2.resize(image, (W // f, H // f), interpolation=cv2.INTER_NEAREST)
    else:
        f = 1
    red = _red(cv2.cvtColor(small, cv2.COLOR_BGR2HSV), cfg)
    # the blobs are labelled in the bounding box of the red pixels only (a fraction of
    # the frame); centroids are shifted back
    bu, bv, bw, bh = cv2.boundingRect(red)
    if bw == 0 or bh == 0:
        return np.zeros((0, 2))
    n, _, stats, cents = cv2.connectedComponentsWithStats(
        np.ascontiguousarray(red[bv:bv + bh, bu:bu + bw]), connectivity=8)
    if n <= 1:
        return np.zeros((0, 2))
    areas = stats[1:, cv2.CC_STAT_AREA].astype(np.int64) * f * f
    order = np.argsort(-areas)[:2]
    keep = order[areas[order] >= cfg.min_marker_area_px]
    if len(keep) == 0:
        return np.zeros((0, 2))
    out = (cents[keep + 1] + np.array([bu, bv], dtype=float)) * f
    return np.asarray(out, dtype=float).reshape(-1, 2)


def select_components(mask: np.ndarray, cfg: MaskConfig, markers: np.ndarray | None = None,
                      offset: tuple[int, int] = (0, 0), extra_frac: float | None = None
                      ) -> tuple[np.ndarray, dict]:
    """Keep the rod's connected components of the binary uint8/bool ``mask`` (rules in the
    module docstring). ``markers`` are frame coordinates; ``offset`` is the mask's top-left
    corner in the frame. ``extra_frac`` (``components: auto``; the extractors that use the
    route, which joins pieces only where they line up): also keep every other component of
    at least this fraction of the largest kept one -- with markers, only those as thick as
    the rod (within ``min_width_frac``) -- instead of ``min_component_frac`` and only
    without markers. Returns (bool mask, info)."""
    import cv2

    m8 = mask.astype(np.uint8, copy=False)
    # one component (or none), the common case, without labelling: each 8-connected
    # component has exactly one outer border, the top level of RETR_CCOMP's two-level
    # hierarchy (a piece inside a hole of another is top level too), found at about a
    # third of the labelling's cost; the mask is then kept as it is
    _, hier = cv2.findContours(m8, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    n_top = 0 if hier is None else int(np.count_nonzero(hier[0][:, 3] < 0))
    if n_top <= 1:
        one = {"n_components": n_top}
        if mask.dtype == bool:  # m8 is a fresh 0/1 copy of the mask
            return m8.view(bool), one
        return m8 != 0, one
    n, labels = label_components(m8)
    info: dict[str, Any] = {"n_components": int(n - 1)}
    if n <= 2:
        return labels > 0, info
    # pixel counts of the labels from the mask's pixels only (a few percent of the frame;
    # np.bincount over the whole frame first converts every label to intp, 10x the cost)
    areas = np.bincount(labels[m8 != 0], minlength=n).astype(float)
    areas[0] = 0
    if cfg.components == "all":
        keep = np.flatnonzero(areas >= cfg.min_component_px)
    else:
        keep = np.zeros(0, int)
        if cfg.components == "auto" and markers is not None and len(markers) == 2:
            found = set()
            r = int(np.ceil(cfg.marker_reach_px))
            H, W = labels.shape
            for mu, mv in np.asarray(markers, float) - np.asarray(offset, float):
                u0, u1 = max(int(mu) - r, 0), min(int(mu) + r + 1, W)
                v0, v1 = max(int(mv) - r, 0), min(int(mv) + r + 1, H)
                if u1 <= u0 or v1 <= v0:
                    continue
                win = labels[v0:v1, u0:u1]
                vv, uu = np.mgrid[v0:v1, u0:u1]
                near = (uu - mu) ** 2 + (vv - mv) ** 2 <= cfg.marker_reach_px**2
                found.update(int(x) for x in np.unique(win[near & (win > 0)]))
            keep = np.array(sorted(found), dtype=int)
        dt = None
        if len(keep) > 1 and cfg.min_width_frac > 0:
            # a thin line that happens to pass a marker is not the rod: keep components at
            # least min_width_frac as thick as the thickest one (max of the distance map)
            dt = cv2.distanceTransform(m8, cv2.DIST_L2, 3)
            half = _component_max(dt, labels, keep)
            keep = keep[half >= cfg.min_width_frac * half.max()]
        near_markers = len(keep) > 0
        if not near_markers:
            keep = np.array([int(np.argmax(areas))])
        if cfg.components == "auto" and (not near_markers or extra_frac is not None):
            frac = cfg.min_component_frac if extra_frac is None else extra_frac
            big = areas[keep].max()
            extra = np.setdiff1d(np.flatnonzero(areas >= max(frac * big,
                                                             cfg.min_component_px)), keep)
            if near_markers and len(extra) and cfg.min_width_frac > 0:
                # pieces of the rod away from the markers (cut by an occluder) are as
                # thick as the rod; blobs and lines of clutter mostly are not
                if dt is None:
                    dt = cv2.distanceTransform(m8, cv2.DIST_L2, 3)
                ref = float(_component_max(dt, labels, keep).max())
                h = _component_max(dt, labels, extra)
                extra = extra[(h >= cfg.min_width_frac * ref)
                              & (h * cfg.min_width_frac <= ref)]
            keep = np.union1d(keep, extra)
    info["n_components_kept"] = int(len(keep))
    return _keep_labels(labels, n, keep), info


def _keep_labels(labels: np.ndarray, n: int, keep: np.ndarray) -> np.ndarray:
    """The bool mask of the pixels whose label (``labels (H, W)``, ``n`` labels) is in
    ``keep``: ``lut[labels]``. With at most 256 labels through ``cv2.LUT`` on 8-bit labels,
    the same mask at a tenth of the cost of NumPy's gather."""
    import cv2

    if n <= 256:
        lut = np.zeros(256, np.uint8)
        lut[keep] = 1
        return cv2.LUT(labels.astype(np.uint8), lut).view(bool)
    lut = np.zeros(n, bool)
    lut[keep] = True
    return lut[labels]


def label_components(m8: np.ndarray) -> tuple[int, np.ndarray]:
    """``cv2.connectedComponents(m8, connectivity=8)`` of the uint8 mask ``m8``: (number of
    labels with the background, labels (H, W)). The labels are 16-bit where they fit (fewer
    than 65535 foreground pixels, so fewer labels): the same labelling at about two thirds
    of the cost of 32-bit labels on a cable mask."""
    import cv2

    if cv2.countNonZero(m8) < 65535:
        return cv2.connectedComponents(m8, connectivity=8, ltype=cv2.CV_16U)
    return cv2.connectedComponents(m8, connectivity=8)


def _component_max(dt: np.ndarray, labels: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Maximum of ``dt`` over each labelled component in ``index``."""
    from scipy import ndimage

    return np.atleast_1d(np.asarray(ndimage.maximum(dt, labels, index), dtype=float))


def _rod_pixels(bgr: np.ndarray, cfg: MaskConfig,
                thr_fixed: float | None = None) -> tuple[np.ndarray, float]:
    """Rod mask (uint8 0/255) of a BGR region and the threshold used (nan for ``hsv``)."""
    import cv2

    hsv = None
    if cfg.rod == "hsv":
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        m = cv2.inRange(hsv, np.array(cfg.rod_hsv_low, np.uint8),
                        np.array(cfg.rod_hsv_high, np.uint8))
        thr = float("nan")
    else:
        # HSV value V = max(B, G, R): no full HSV conversion of the region (the region
        # made contiguous first: cv2.split of a strided ROI view costs twice as much)
        b, g, r = cv2.split(np.ascontiguousarray(bgr))
        v = cv2.max(cv2.max(b, g), r)
        kind = cv2.THRESH_BINARY_INV if cfg.rod == "dark" else cv2.THRESH_BINARY
        if cfg.threshold_mode == "adaptive":
            c = cfg.adaptive_c if cfg.rod == "dark" else -cfg.adaptive_c
            m = cv2.adaptiveThreshold(v, 255, cv2.ADAPTIVE_THRESH_MEAN_C, kind,
                                      cfg.adaptive_block_px, c)
            thr = float("nan")
            lim = int(cfg.value_limit)
            if cfg.rod == "dark" and 0 < lim < 255:
                m = cv2.bitwise_and(m, cv2.threshold(v, lim, 255, cv2.THRESH_BINARY_INV)[1])
            elif cfg.rod == "bright" and 0 < lim < 255:
                m = cv2.bitwise_and(m, cv2.threshold(v, lim - 1, 255, cv2.THRESH_BINARY)[1])
        elif thr_fixed is not None and np.isfinite(thr_fixed):
            thr, m = cv2.threshold(v, thr_fixed, 255, kind)
        elif cfg.threshold_mode == "otsu":
            thr, m = cv2.threshold(v, 0, 255, kind | cv2.THRESH_OTSU)
        else:
            thr, m = cv2.threshold(v, cfg.threshold, 255, kind)
    if cfg.exclude_red:  # marker pixels are never rod pixels
        if hsv is not None:
            m = cv2.bitwise_and(m, cv2.bitwise_not(_red(hsv, cfg)))
        else:
            # only the candidate pixels can lose their rod label: convert just those
            pts = cv2.findNonZero(m)
            if pts is not None:
                pts = pts.reshape(-1, 2)
                uu, vv = pts[:, 0], pts[:, 1]
                px_hsv = cv2.cvtColor(np.ascontiguousarray(bgr[vv, uu][:, None, :]),
                                      cv2.COLOR_BGR2HSV)
                red = _red(px_hsv, cfg).ravel() > 0
                if red.any():
                    m[vv[red], uu[red]] = 0
    k = int(cfg.open_kernel_px)
    if k > 1:
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, ker)
    return m, float(thr)


def _roi(markers: np.ndarray, shape: tuple[int, int], cfg: MaskConfig) -> tuple[int, ...]:
    H, W = shape
    dist = float(np.linalg.norm(markers[1] - markers[0]))
    g = cfg.roi_margin_px + cfg.roi_margin_rel * dist
    lo = np.floor(markers.min(axis=0) - g).astype(int)
    hi = np.ceil(markers.max(axis=0) + g).astype(int)
    return max(lo[0], 0), max(lo[1], 0), min(hi[0] + 1, W), min(hi[1] + 1, H)


def prepare(image: Any, cfg: MaskConfig, extra_frac: float | None = None) -> Prepared:
    """The rod's pixels of a mask or BGR frame (steps in the module docstring);
    ``extra_frac``: see ``select_components``."""
    a, is_mask = _as_input(image)
    info: dict[str, Any] = {"input": "mask" if is_mask else "bgr"}
    if is_mask:
        import cv2

        m = a if a.dtype == bool else a != 0
        # work on the bounding box of the mask's pixels (plus 1 px): a cable covers a few
        # per cent of a photograph
        u0, v0, bw, bh = cv2.boundingRect(np.ascontiguousarray(m).view(np.uint8))
        if bw and bh:
            H, W = m.shape
            u0, v0 = max(u0 - 1, 0), max(v0 - 1, 0)
            m = m[v0:min(v0 + bh + 2, H), u0:min(u0 + bw + 2, W)]
        keep, cinfo = select_components(m, cfg, None, extra_frac=extra_frac)
        info.update(cinfo)
        keep = np.ascontiguousarray(keep)
        return Prepared(keep, (u0, v0), None, None, info)
    H, W = a.shape[:2]
    markers = find_markers(a, cfg)
    info["markers_found"] = int(len(markers))
    markers = markers if len(markers) == 2 else None
    box = (0, 0, W, H)
    if cfg.roi and markers is not None:
        box = _roi(markers, (H, W), cfg)
    thr = -1.0
    for attempt in range(2):
        u0, v0, u1, v1 = box
        # a regrown ROI keeps the first ROI's (Otsu) threshold: the whole frame's histogram
        # is less reliable (uneven lighting, clutter)
        m, thr = _rod_pixels(a[v0:v1, u0:u1], cfg, None if attempt == 0 else thr)
        keep, cinfo = select_components(m, cfg, markers, (u0, v0), extra_frac)
        if attempt == 0 and box != (0, 0, W, H) and _touches_inner_edge(keep, box, (H, W)):
            box = (0, 0, W, H)
            info["roi_grown"] = True
            continue
        break
    info.update(cinfo)
    info["threshold"] = thr
    info["roi"] = tuple(int(x) for x in box)
    return Prepared(keep, (box[0], box[1]), None, markers, info)


def _touches_inner_edge(keep: np.ndarray, box, shape) -> bool:
    u0, v0, u1, v1 = box
    H, W = shape
    return bool(
        (u0 > 0 and keep[:, 0].any()) or (v0 > 0 and keep[0, :].any())
        or (u1 < W and keep[:, -1].any()) or (v1 < H and keep[-1, :].any())
    )


def _pixels(keep: np.ndarray, offset: tuple[int, int]) -> np.ndarray:
    import cv2

    m8 = keep.view(np.uint8) if keep.flags.c_contiguous else keep.astype(np.uint8)
    pts = cv2.findNonZero(m8)  # raster order, as np.nonzero
    if pts is None:
        return np.zeros((0, 2))
    return offset_pixels(pts, offset)


def offset_pixels(pts: np.ndarray, offset: Any) -> np.ndarray:
    """(n, 2) float64 pixels: the integer points ``pts`` (n, 1, 2) or (n, 2) of
    ``cv2.findNonZero`` plus ``offset`` (2,). The same values as ``np.add(pts, offset)``,
    added per column: a broadcast add over rows of two runs its inner loop once per row,
    four times the cost here."""
    off = np.asarray(offset, dtype=float)
    x = pts.reshape(-1, 2).astype(np.float64)
    x[:, 0] += off[0]
    x[:, 1] += off[1]
    return x


def mask_loops(keep: np.ndarray, min_hole_px: int = 4) -> int:
    """Number of holes in the rod mask (each closed loop of the rod encloses one)."""
    import cv2

    if not keep.any():
        return 0
    m8 = keep.astype(np.uint8)
    contours, hier = cv2.findContours(m8, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if hier is None:
        return 0
    n = 0
    for c, h in zip(contours, hier[0], strict=False):
        if h[3] >= 0 and cv2.contourArea(c) >= min_hole_px:
            n += 1
    return n


def fill_small_holes(keep: np.ndarray, max_hole_px: int) -> np.ndarray:
    """The bool mask with every hole smaller than ``max_hole_px`` pixels filled (speckle in
    a noisy mask; a loop of the rod encloses a far larger hole)."""
    import cv2

    m8 = keep.astype(np.uint8)
    contours, hier = cv2.findContours(m8, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if hier is None:
        return keep
    small = [c for c, h in zip(contours, hier[0], strict=False)
             if h[3] >= 0 and cv2.contourArea(c) < max_hole_px]
    if not small:
        return keep
    cv2.drawContours(m8, small, -1, 1, -1)
    return m8 > 0
