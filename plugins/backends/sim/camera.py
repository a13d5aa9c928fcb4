"""A pinhole camera above the simulated rod's plane, and a fast renderer of rod frames.

Pure code: no dependency on the backend class. The rod lies in the world plane z = 0; the
camera sits at ``position_m`` = (x, y, z) above it looking straight down (optionally tilted
by ``tilt_rad`` about its own x axis). Image axes: u grows with world x, v grows with
*decreasing* world y (so +y is "up" in the picture, as in the paper's figures). The
plane-to-image map is the homography ``H = K [r1 r2 t]`` of that pinhole model.

Defaults: a 640 x 480 frame, focal length 510 px at 1.5 m height (340 px per metre on the
plane), centred on (0.30, 0.15) m, so the union of the ``paper_sim`` workspace
(x in [-0.05, 0.85] m, y in [-0.15, 0.8] m) and the ``dual_arm`` gripper workspace
(x in [-0.3, 0.9] m, y in [-0.5, 0.6] m) -- x in [-0.3, 0.9], y in [-0.5, 0.8] -- fits in the
frame: u in [116, 524] of 640, v in [19, 461] of 480 (``Camera.fits`` checks a box).

Rendering (``Camera.render``): a light background, the rod drawn as an anti-aliased
polyline ``rod_thickness_m`` wide (sub-pixel precise: ``cv2.polylines`` with ``shift``),
and one red disc per gripper. The marker of end k is placed *beyond* that end along the
outward end tangent (``-tangent`` at end 0, ``+tangent`` at end 1), its centre
``rod_thickness/2 + marker_gap_m + marker_radius`` from the end point, so the marker never
overlaps the rod's own pixels: a mask of the rod does not contain marker pixels, and a marker
centroid lies next to (not on) its end. Marker 0 belongs to end 0.

Difficulty knobs (all off by default): Gaussian pixel noise ``noise_sigma`` (a random window
of a noise field twice the frame's size, drawn once per camera from ``seed``), Gaussian blur
``blur_sigma_px``, lighting ``gain`` / ``offset`` (plus a linear ``light_gradient`` across the
frame), ``clutter`` random non-red blobs and lines (half of them dark, like the rod),
``occlusion`` a light rectangle covering that fraction of the rod's length in its middle part.
Random choices come from ``rng`` (a ``numpy.random.Generator``) or from ``seed``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Camera", "CameraConfig"]

_SHIFT = 4  # sub-pixel bits for cv2 drawing
_ONE = 1 << _SHIFT


@dataclass
class CameraConfig:
    """Pinhole camera and renderer settings (SI units on the plane, pixels on the image)."""

    width: int = 640
    height: int = 480
    focal_px: float = 510.0
    position_m: list[float] = field(default_factory=lambda: [0.30, 0.15, 1.5])
    tilt_rad: float = 0.0  # rotation about the camera x axis (0: looking straight down)
    rod_thickness_m: float = 0.012
    marker_radius_m: float = 0.015
    marker_gap_m: float = 0.01  # free space between the rod's end cap and its marker
    rod_bgr: list[int] = field(default_factory=lambda: [40, 40, 40])
    background_bgr: list[int] = field(default_factory=lambda: [225, 225, 225])
    marker_bgr: list[int] = field(default_factory=lambda: [30, 30, 220])
    occluder_bgr: list[int] = field(default_factory=lambda: [200, 185, 160])
    noise_sigma: float = 0.0  # grey levels
    blur_sigma_px: float = 0.0
    gain: float = 1.0
    offset: float = 0.0
    light_gradient: float = 0.0  # relative brightness change from the left to the right edge
    clutter: int = 0  # number of random blobs / lines
    occlusion: float = 0.0  # fraction of the rod's length hidden by a rectangle
    seed: int = 0

    def validate(self) -> None:
        """Refuse values no camera can have (ValueError naming the key and what is allowed)."""
        if self.width < 16 or self.height < 16:
            raise ValueError(f"image size {self.width}x{self.height} too small (>= 16 px)")
        if self.width > 8192 or self.height > 8192:
            raise ValueError(f"image size {self.width}x{self.height} too large (<= 8192 px a "
                             "side; one frame is rendered and searched per control step)")
        if not _finite(self.focal_px) or self.focal_px <= 0:
            raise ValueError(f"focal_px must be > 0, got {self.focal_px}")
        if len(self.position_m) != 3 or not all(map(_finite, self.position_m)) \
                or self.position_m[2] <= 0:
            raise ValueError(f"position_m must be [x, y, z > 0] (metres, camera above the rod's "
                             f"plane), got {self.position_m}")
        if not _finite(self.tilt_rad) or abs(self.tilt_rad) >= math.pi / 2:
            raise ValueError(f"tilt_rad must be in (-pi/2, pi/2) (the camera must look at the "
                             f"plane), got {self.tilt_rad}")
        for key in ("rod_thickness_m", "marker_radius_m"):
            if not _finite(getattr(self, key)) or getattr(self, key) <= 0:
                raise ValueError(f"{key} must be > 0 (metres), got {getattr(self, key)}")
        for key, hi in (("noise_sigma", 255.0), ("blur_sigma_px", 100.0), ("marker_gap_m", 1.0)):
            v = getattr(self, key)
            if not _finite(v) or not 0.0 <= v <= hi:
                raise ValueError(f"{key} must be in [0, {hi:g}], got {v}")
        if not _finite(self.gain) or not 0.0 < self.gain <= 10.0:
            raise ValueError(f"gain must be in (0, 10] (a brightness factor), got {self.gain}")
        if not _finite(self.offset) or abs(self.offset) > 255:
            raise ValueError(f"offset must be in [-255, 255] grey levels, got {self.offset}")
        if not _finite(self.light_gradient) or abs(self.light_gradient) > 2.0:
            raise ValueError(f"light_gradient must be in [-2, 2] (the relative brightness "
                             f"change across the frame), got {self.light_gradient}")
        if self.clutter < 0:
            raise ValueError(f"clutter must be >= 0 (a number of blobs / lines), got "
                             f"{self.clutter}")
        if not 0.0 <= self.occlusion < 1.0:
            raise ValueError(f"occlusion must be in [0, 1), got {self.occlusion}")
        for key in ("rod_bgr", "background_bgr", "marker_bgr", "occluder_bgr"):
            v = list(getattr(self, key))
            if len(v) != 3 or not all(isinstance(x, int) and 0 <= x <= 255 for x in v):
                raise ValueError(f"{key} must be three integers [b, g, r] in 0..255, got {v}")


def _finite(x: Any) -> bool:
    try:
        return math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


def _rotation(tilt_rad: float) -> np.ndarray:
    """World -> camera rotation: camera x = world x, camera y = -world y, camera z = -world z
    (looking down), then tilted about the camera x axis."""
    R0 = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    c, s = math.cos(tilt_rad), math.sin(tilt_rad)
    Rt = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    return Rt @ R0


class Camera:
    """Pinhole camera over the plane z = 0 and a frame renderer; see the module docstring.

    ``Camera(cfg)`` with a ``CameraConfig`` or ``Camera(**params)``.
    """

    Config = CameraConfig

    def __init__(self, cfg: CameraConfig | None = None, **params: Any) -> None:
        if cfg is None:
            cfg = CameraConfig(**params)
        elif params:
            import dataclasses

            cfg = dataclasses.replace(cfg, **params)
        cfg.validate()
        self.cfg = cfg
        self.K = np.array(
            [[cfg.focal_px, 0.0, cfg.width / 2.0], [0.0, cfg.focal_px, cfg.height / 2.0],
             [0.0, 0.0, 1.0]]
        )
        self.R = _rotation(cfg.tilt_rad)
        C = np.asarray(cfg.position_m, dtype=float)
        self.t = -self.R @ C
        self.H = self.K @ np.column_stack([self.R[:, 0], self.R[:, 1], self.t])
        self.H_inv = np.linalg.inv(self.H)
        self._background: np.ndarray | None = None

    # ------------------------------------------------------------------ geometry
    @property
    def px_per_m(self) -> float:
        """Image scale at the optical axis' intersection with the plane (pixels per metre)."""
        return float(self.cfg.focal_px / self.cfg.position_m[2])

    def project(self, points_m) -> np.ndarray:
        """(N, 2) plane points (x, y) in metres -> (N, 2) pixels (u, v)."""
        P = np.asarray(points_m, dtype=float).reshape(-1, 2)
        h = P @ self.H[:, :2].T + self.H[:, 2]
        return h[:, :2] / h[:, 2:3]

    def unproject(self, pixels) -> np.ndarray:
        """(N, 2) pixels (u, v) -> (N, 2) plane points (x, y) in metres (inverse of project)."""
        Q = np.asarray(pixels, dtype=float).reshape(-1, 2)
        h = Q @ self.H_inv[:, :2].T + self.H_inv[:, 2]
        return h[:, :2] / h[:, 2:3]

    def fits(self, box_m, margin_px: float = 0.0) -> bool:
        """True when the plane rectangle ``(xmin, xmax, ymin, ymax)`` projects inside the frame."""
        x0, x1, y0, y1 = box_m
        uv = self.project([[x0, y0], [x0, y1], [x1, y0], [x1, y1]])
        return bool(
            np.all(uv[:, 0] >= margin_px) and np.all(uv[:, 0] <= self.cfg.width - 1 - margin_px)
            and np.all(uv[:, 1] >= margin_px)
            and np.all(uv[:, 1] <= self.cfg.height - 1 - margin_px)
        )

    def _scale_at(self, point_m) -> float:
        """Local pixels per metre at a plane point (equals ``px_per_m`` without tilt)."""
        p = np.asarray(point_m, dtype=float)
        a = self.project(np.array([p, p + [1e-3, 0.0]]))
        return float(np.linalg.norm(a[1] - a[0]) / 1e-3)

    # ------------------------------------------------------------------ rendering
    def marker_positions(self, centerline_m, ends=None) -> np.ndarray:
        """(2, 2) marker centres in metres: beyond end 0 and end 1 along the outward tangent.

        The tangent is the end pose's angle when ``ends`` is given (theta points from end 0
        towards end 1), else the centerline's end segment."""
        c = np.asarray(centerline_m, dtype=float)
        cfg = self.cfg
        d = 0.5 * cfg.rod_thickness_m + cfg.marker_gap_m + cfg.marker_radius_m
        if ends is not None:
            e = np.asarray(ends, dtype=float).reshape(2, 3)
            t0 = np.array([math.cos(e[0, 2]), math.sin(e[0, 2])])
            t1 = np.array([math.cos(e[1, 2]), math.sin(e[1, 2])])
        else:
            t0 = c[1] - c[0]
            t1 = c[-1] - c[-2]
            t0 = t0 / max(np.linalg.norm(t0), 1e-12)
            t1 = t1 / max(np.linalg.norm(t1), 1e-12)
        return np.array([c[0] - d * t0, c[-1] + d * t1])

    def _base(self) -> np.ndarray:
        if self._background is None:
            cfg = self.cfg
            img = np.empty((cfg.height, cfg.width, 3), np.uint8)
            img[:] = np.asarray(cfg.background_bgr, np.uint8)
            self._background = img
        return self._background.copy()

    def render(self, centerline_m, ends=None, rng: np.random.Generator | None = None):
        """Draw one frame of the rod.

        centerline_m: (N, 2) metres; ends: ((x0, y0, th0), (x1, y1, th1)) or None (tangents
        from the centerline). Returns ``(image, info)``: image (H, W, 3) BGR uint8; info has
        ``centerline_px`` (N, 2) the ground-truth pixel centerline, ``markers_px`` (2, 2)
        marker centres (marker 0 next to end 0), ``rod_thickness_px``, ``marker_radius_px``,
        ``occluder_px`` (x0, y0, x1, y1) or None.
        """
        import cv2

        cfg = self.cfg
        if rng is None:
            rng = np.random.default_rng(cfg.seed)
        c = np.asarray(centerline_m, dtype=float)
        uv = self.project(c)
        mk = self.project(self.marker_positions(c, ends))
        scale = self._scale_at(c[len(c) // 2])
        thick = max(1, int(round(cfg.rod_thickness_m * scale)))
        rad = max(2.0, cfg.marker_radius_m * scale)
        img = self._base()
        if cfg.clutter > 0:
            self._clutter(img, rng, uv, mk, cv2)
        pts = np.round(uv * _ONE).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, tuple(int(v) for v in cfg.rod_bgr), thick,
                      cv2.LINE_AA, _SHIFT)
        for m in mk:
            cv2.circle(img, (int(round(m[0] * _ONE)), int(round(m[1] * _ONE))),
                       int(round(rad * _ONE)), tuple(int(v) for v in cfg.marker_bgr), -1,
                       cv2.LINE_AA, _SHIFT)
        occ = None
        if cfg.occlusion > 0:
            occ = self._occlude(img, uv, thick, rng, cv2)
        if cfg.light_gradient != 0.0:
            # fixed-point gain map (gain x 64 in uint8), saturating multiply: fast
            img = cv2.multiply(img, self._light_map(), scale=1.0 / 64.0, dtype=cv2.CV_8U)
            if cfg.offset != 0.0:
                img = cv2.convertScaleAbs(img, alpha=1.0, beta=cfg.offset)
        elif cfg.gain != 1.0 or cfg.offset != 0.0:
            img = cv2.convertScaleAbs(img, alpha=cfg.gain, beta=cfg.offset)
        if cfg.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), cfg.blur_sigma_px)
        if cfg.noise_sigma > 0:
            # a random window of a cached noise field twice the frame (seeded once): fresh
            # noise per frame in effect, without drawing 0.9 M normals per frame
            pos, neg = self._noise_field()
            du = int(rng.integers(0, cfg.width + 1))
            dv = int(rng.integers(0, cfg.height + 1))
            win = (slice(dv, dv + cfg.height), slice(du, du + cfg.width))
            img = cv2.subtract(cv2.add(img, pos[win]), neg[win])  # saturating uint8
        info = {
            "centerline_px": uv,
            "markers_px": mk,
            "rod_thickness_px": float(thick),
            "marker_radius_px": float(rad),
            "occluder_px": occ,
        }
        return img, info

    def _light_map(self) -> np.ndarray:
        if getattr(self, "_light", None) is None:
            cfg = self.cfg
            g = cfg.gain * (1.0 + cfg.light_gradient
                            * (np.arange(cfg.width, dtype=np.float64) / cfg.width - 0.5))
            row = np.clip(np.round(64.0 * g), 0, 255).astype(np.uint8)
            self._light = np.ascontiguousarray(
                np.broadcast_to(row[None, :, None], (cfg.height, cfg.width, 3)))
        return self._light

    def _noise_field(self) -> tuple[np.ndarray, np.ndarray]:
        if getattr(self, "_noise", None) is None:
            import cv2

            cfg = self.cfg
            f = np.empty((2 * cfg.height, 2 * cfg.width, 3), np.int16)
            cv2.setRNGSeed(int(cfg.seed) + 1)
            cv2.randn(f, 0, cfg.noise_sigma)
            self._noise = (np.clip(f, 0, 255).astype(np.uint8),
                           np.clip(-f, 0, 255).astype(np.uint8))
        return self._noise

    def _clutter(self, img, rng, uv, mk, cv2) -> None:
        """Random non-red ellipses and lines; dark ones look like the rod. Kept away from the
        markers (red-free by construction: hues 20..160 or grey)."""
        cfg = self.cfg
        H, W = cfg.height, cfg.width
        for i in range(cfg.clutter):
            for _ in range(20):
                p = rng.uniform([0, 0], [W, H])
                if np.min(np.linalg.norm(mk - p, axis=1)) > 40:
                    break
            if i % 2 == 0:
                v = int(rng.integers(20, 90))
                col = (v, v, v)
            else:
                hue = int(rng.integers(20, 160))  # OpenCV hue: red is < 10 or > 170
                hsv = np.uint8([[[hue, int(rng.integers(80, 255)), int(rng.integers(120, 255))]]])
                col = tuple(int(x) for x in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])
            if rng.random() < 0.5:
                axes = (int(rng.integers(3, 25)), int(rng.integers(3, 25)))
                cv2.ellipse(img, (int(p[0]), int(p[1])), axes, float(rng.uniform(0, 180)), 0,
                            360, col, -1, cv2.LINE_AA)
            else:
                q = p + rng.normal(0, 40, size=2)
                cv2.line(img, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), col,
                         int(rng.integers(1, 4)), cv2.LINE_AA)

    def _occlude(self, img, uv, thick, rng, cv2):
        """A rectangle covering ``occlusion`` x the rod's length somewhere in its middle."""
        cfg = self.cfg
        seg = np.linalg.norm(np.diff(uv, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        L = s[-1]
        span = cfg.occlusion * L
        a = rng.uniform(0.2 * L, max(0.2 * L, 0.8 * L - span))
        sel = uv[(s >= a) & (s <= a + span)]
        if len(sel) == 0:
            return None
        lo = np.floor(sel.min(0) - thick).astype(int)
        hi = np.ceil(sel.max(0) + thick).astype(int)
        cv2.rectangle(img, (int(lo[0]), int(lo[1])), (int(hi[0]), int(hi[1])),
                      tuple(int(v) for v in cfg.occluder_bgr), -1)
        return (int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1]))
