"""Is an extracted centerline plausible? Checks run on every centerline before it is used.

A centerline can be well formed (N finite, ordered, equidistant points) and still plainly
wrong: a 43 px stub of a 272 px rod in heavy noise, a path through clutter, a chord across
a rod hidden by 90 %. Such a frame must be a *bad frame* (the loop holds the robot and
aborts the target after ``max_bad_frames``), not a silently wrong shape. Each check below
measures one thing; a centerline failing any one raises ``ObservationError`` with the
measured value, the limit and the key that sets it.

Measured (``measure``; ``info["plausibility"]`` of the extractor holds the values):

* ``mask_coverage``: the fraction of the rod's skeleton (the route's skeleton branches of
  rod width: spurs and clutter-wide or -thin branches are not rod) within ``w / 2 + 2`` px
  of the centerline (w: rod width); for the variants without the route, the fraction of
  the mask's pixels. A stub or a path that skips part of the rod leaves much of it
  uncovered. Limit ``min_mask_coverage``.
* ``off_mask_frac`` / ``off_mask_run``: the fraction of the centerline's points farther
  than ``max(1.5, w / 4)`` px from every rod pixel, and the longest run of such points as a
  fraction of the centerline's length (continuity: a bridged gap, a chord across a hidden
  part). Limits ``max_off_mask_frac`` and ``max_off_mask_run``.
* ``end_marker_rel``: with two markers (``markers_px`` given by the backend, else the two
  red markers found in the frame), the larger distance between an end point and its marker
  (the better of the two assignments), divided by the reference length (the expected
  length, else the larger of the centerline's length and the marker distance). Each
  gripper holds one end. Limit ``max_end_marker_rel``; a distance of up to
  ``max_end_marker_w`` rod widths always passes (a marker sits a fixed few widths beyond
  its end: on a short rod that is a large fraction of the length).
* ``length_ratio``: the centerline's length / the expected length, when one is known:
  ``expected_length_px`` if set, else (in the servo loop, ``observe``) the median length of
  the first ``learn_frames`` plausible frames. A rod does not stretch or shrink much.
  Limits ``min_length_ratio`` / ``max_length_ratio``.
* ``jump_rel``: with the previous frame's centerline (same N), the RMS point distance
  between the two, divided by the reference length. One control period moves the rod by a
  few pixels. Limit ``max_jump_rel``.

The defaults were set from measured distributions of correct centerlines (RMS error <= 5
px against the truth): on the sim camera frames end_marker_rel 0.04-0.05 and length_ratio
0.95-1.02, on the UR5 simulated cell (1500 random-motion frames) end_marker_rel <= 0.071
(<= 3.9 rod widths) and length_ratio >= 0.97. They accept every correct clean, noise-50,
blurred, cluttered (100 blobs) and occluded (0.12) frame, and reject the wrong ones at
noise 150, occlusion 0.9 and clutter 500 (``tests/plugins/test_centerline_plausibility.py``;
``bench_centerline`` counts rejections and accepted-but-wrong frames per level).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rodexp.interfaces import ObservationError

__all__ = ["PlausibilityConfig", "check", "learned_length", "measure"]


@dataclass
class PlausibilityConfig:
    """Limits of the plausibility checks (see the module docstring). ``enabled: false``
    turns every check off; a limit of 0 (or >= 1 for a fraction maximum) turns one off."""

    enabled: bool = True
    min_mask_coverage: float = 0.5
    max_off_mask_frac: float = 0.4
    max_off_mask_run: float = 0.4
    max_end_marker_rel: float = 0.1
    max_end_marker_w: float = 3.0  # ... or within 3 rod widths
    expected_length_px: float = 0.0  # 0: learned in the loop from the first good frames
    learn_frames: int = 3
    min_length_ratio: float = 0.9
    max_length_ratio: float = 1.1
    max_jump_rel: float = 0.15

    def validate(self) -> None:
        for k in ("min_mask_coverage", "max_off_mask_frac", "max_off_mask_run"):
            v = getattr(self, k)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"plausibility.{k} must be in [0, 1], got {v}")
        for k in ("max_end_marker_rel", "max_end_marker_w", "expected_length_px",
                  "min_length_ratio",
                  "max_length_ratio", "max_jump_rel"):
            if getattr(self, k) < 0:
                raise ValueError(f"plausibility.{k} must be >= 0, got {getattr(self, k)}")
        if self.learn_frames < 0:
            raise ValueError(f"plausibility.learn_frames must be >= 0, got {self.learn_frames}")
        if self.max_length_ratio and self.max_length_ratio < self.min_length_ratio:
            raise ValueError("plausibility.max_length_ratio must be >= min_length_ratio")


def _length(c: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum())


def measure(c: np.ndarray, mask: np.ndarray, offset, width: float,
            markers: np.ndarray | None = None, previous: np.ndarray | None = None,
            expected_length: float = 0.0, skeleton: np.ndarray | None = None
            ) -> dict[str, Any]:
    """The measures of the module docstring for the centerline c (N, 2) frame pixels
    against the bool rod ``mask`` (h, w) whose top-left corner is at ``offset`` (u0, v0)
    in the frame. ``markers``: (2, 2) frame pixels or None; ``previous``: (N, 2) or None;
    ``skeleton``: (M, 2) frame pixels of the rod's skeleton (the route's), or None (then
    the coverage is of the mask's pixels)."""
    import cv2

    c = np.asarray(c, dtype=float)
    out: dict[str, float] = {}
    L = _length(c)
    out["length_px"] = L
    m8 = mask.view(np.uint8) if mask.dtype == bool and mask.flags.c_contiguous \
        else mask.astype(np.uint8)
    n_mask = int(cv2.countNonZero(m8))
    q = c - np.asarray(offset, dtype=float)
    # coverage: skeleton pixels within w / 2 + 2 of the curve
    r = 0.5 * width + 2.0
    if skeleton is not None and len(skeleton):
        # the band drawn on a grid coarser by fd (a wide rod: 1 / fd^2 of the drawing)
        fd = max(1, int(width // 4))
        h, w = m8.shape
        band = np.zeros((h // fd + 2, w // fd + 2), np.uint8)
        pts = np.round((q + 0.5) / fd * 4).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(band, [pts], False, 1, max(1, int(round(2 * r / fd))), cv2.LINE_8, 2)
        k = np.floor((np.asarray(skeleton, float) - np.asarray(offset, float) + 0.5)
                     / fd).astype(int)
        bh, bw = band.shape
        ok = (k[:, 0] >= 0) & (k[:, 0] < bw) & (k[:, 1] >= 0) & (k[:, 1] < bh)
        hit = np.zeros(len(k), bool)
        hit[ok] = band[k[ok, 1], k[ok, 0]] > 0
        out["mask_coverage"] = float(np.mean(hit))
    else:
        band = np.zeros_like(m8)
        pts = np.round(q * 4).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(band, [pts], False, 1, max(1, int(round(2 * r))), cv2.LINE_8, 2)
        out["mask_coverage"] = (float(cv2.countNonZero(cv2.bitwise_and(band, m8)))
                                / max(n_mask, 1))
    # points off the mask: no rod pixel within tol px (a disc of offsets around each point)
    off = ~_near_mask(mask, q, max(1.5, 0.25 * width))
    out["off_mask"] = off  # (N,) bool, popped by the pipeline (info["interpolated"])
    out["off_mask_frac"] = float(np.mean(off))
    run = best = 0
    for o in off.tolist():
        run = run + 1 if o else 0
        best = max(best, run)
    out["off_mask_run"] = float(best) / max(len(c) - 1, 1)
    ref_len = expected_length if expected_length > 0 else L
    if markers is not None and len(markers) == 2:
        mk = np.asarray(markers, dtype=float).reshape(2, 2)
        if expected_length <= 0:
            ref_len = max(L, float(np.linalg.norm(mk[1] - mk[0])))
        a, b = c[0], c[-1]
        d = min(max(np.linalg.norm(a - mk[0]), np.linalg.norm(b - mk[1])),
                max(np.linalg.norm(a - mk[1]), np.linalg.norm(b - mk[0])))
        out["end_marker_rel"] = float(d) / max(ref_len, 1e-9)
        out["end_marker_w"] = float(d) / max(width, 1e-9)
    if expected_length > 0:
        out["length_ratio"] = L / expected_length
    if previous is not None and np.shape(previous) == c.shape:
        p = np.asarray(previous, dtype=float)
        out["jump_rel"] = float(np.sqrt(np.mean(np.sum((c - p) ** 2, axis=1)))) / max(
            ref_len, 1e-9)
    return out


def _near_mask(mask: np.ndarray, q: np.ndarray, tol: float) -> np.ndarray:
    """(N,) bool: some pixel of the bool ``mask`` lies within ``tol`` px of each point q
    (N, 2) (u, v) in the mask's frame."""
    h, w = mask.shape
    du, dv = _disc(float(tol))
    iu = np.round(q[:, 0]).astype(int)[:, None] + du[None, :]
    iv = np.round(q[:, 1]).astype(int)[:, None] + dv[None, :]
    inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
    hit = np.zeros(iu.shape, bool)
    hit[inside] = mask[iv[inside], iu[inside]]
    return hit.any(axis=1)


_DISCS: dict[float, tuple[np.ndarray, np.ndarray]] = {}


def _disc(tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (du, dv) of the integer points within ``tol`` px of the origin (cached: the
    rod width, hence tol, repeats from frame to frame)."""
    d = _DISCS.get(tol)
    if d is None:
        r = int(np.ceil(tol))
        du, dv = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1))
        disc = du * du + dv * dv <= tol * tol
        d = (du[disc], dv[disc])
        if len(_DISCS) >= 64:
            _DISCS.clear()
        _DISCS[tol] = d
    return d


_LIMITS = (  # (measure, key, is an upper limit, what it means)
    ("mask_coverage", "min_mask_coverage", False, "covers too little of the rod mask"),
    ("off_mask_frac", "max_off_mask_frac", True, "has too many points off the rod mask"),
    ("off_mask_run", "max_off_mask_run", True, "leaves the rod mask for too long a stretch"),
    ("end_marker_rel", "max_end_marker_rel", True, "ends too far from the markers"),
    ("length_ratio", "min_length_ratio", False, "is too short for the rod"),
    ("length_ratio", "max_length_ratio", True, "is too long for the rod"),
    ("jump_rel", "max_jump_rel", True, "jumped too far from the previous frame"),
)


def check(measures: dict[str, float], cfg: PlausibilityConfig, where: str = "") -> None:
    """Raise ObservationError naming the first failed check (value, limit, config key)."""
    if not cfg.enabled:
        return
    for name, key, upper, text in _LIMITS:
        if name not in measures:
            continue
        lim = float(getattr(cfg, key))
        v = measures[name]
        if upper:
            off = (0 < lim < (1.0 if name in ("off_mask_frac", "off_mask_run") else np.inf)
                   and v > lim)
        else:
            off = lim > 0 and v < lim
        if off and name == "end_marker_rel" and measures.get(
                "end_marker_w", np.inf) <= cfg.max_end_marker_w:
            off = False  # within a few rod widths of its marker: fine on any rod length
        if off:
            raise ObservationError(
                f"{where}implausible centerline: it {text} ({name} = {v:.3g}, limit "
                f"{'<=' if upper else '>='} {lim:g}: centerline.plausibility.{key})")


def learned_length(lengths: list[float], cfg: PlausibilityConfig) -> float:
    """The expected length: ``expected_length_px`` if set, else the median of the first
    ``learn_frames`` plausible lengths once that many were seen (0 before)."""
    if cfg.expected_length_px > 0:
        return float(cfg.expected_length_px)
    if cfg.learn_frames > 0 and len(lengths) >= cfg.learn_frames:
        first = tuple(lengths[: cfg.learn_frames])
        if _LEARNED.get("key") != first:  # the same first frames every call once learned
            _LEARNED["key"] = first
            _LEARNED["value"] = float(np.median(first))
        return _LEARNED["value"]
    return 0.0


_LEARNED: dict[str, Any] = {}  # the last median of learned_length (np.median costs 40 us)

