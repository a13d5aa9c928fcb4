"""Task ``bench_centerline``: speed, accuracy, coverage and plausibility of the extractors.

1. **Rendered frames.** ``n_frames`` rod shapes are drawn once from the simulator (random
   reachable gripper poses, alternating over ``layouts``), each rendered by the sim camera
   (``rodexp.plugins.backends.sim.camera``) at every difficulty level of ``difficulties``:
   ``clean``; ``noise`` (Gaussian pixel noise, sigma 12); ``blur_light`` (blur sigma 1.5 px,
   gain 0.75, offset +10, a 40 % brightness gradient); ``clutter`` (25 random blobs and lines,
   half of them dark like the rod, plus noise 5); ``occlusion`` (a rectangle hiding 12 % of
   the rod in its middle part); ``crossed`` (a second rod, light blue, lying across the rod:
   one or two gaps in its mask); harder levels for the plausibility checks: ``noise50``,
   ``clutter100``, ``occlusion30`` (frames that are still readable), ``noise100``,
   ``noise150``, ``occlusion90``, ``clutter500`` (frames on which the extractors used to
   return plainly wrong centerlines without a word). The same shapes are used at every
   level. Every extractor runs on every frame through ``observe`` -- the servo loop's entry
   point (BGR input, the whole pipeline: markers, ROI, mask, route, curve, ordering,
   resampling, plausibility checks) -- with what the sim backend tells the loop: the first
   marker (``reference_px``: the curve starts at end 0), both markers (``markers_px``) and
   the rod's length in pixels (``rod_length_px``: what the loop learns from its first good
   frames); the extractor is reset before each frame (frames are independent).
   Per extractor and level: median ``extract_ms`` (wall) and ``extract_cpu_ms`` (this
   thread's CPU time, less sensitive to other load on the machine), mean
   ``centerline_error_px`` (mean distance of the extracted points to the ground-truth pixel
   polyline), mean and worst ``ordered_error_px`` (mean distance between the i-th extracted
   point and the i-th of N equidistant ground-truth points), ``failures`` (frames rejected
   with ObservationError: bad frames in the loop) and ``wrong`` (frames *accepted* whose
   RMS ordered error exceeds ``wrong_px``: silently wrong centerlines). With
   ``single_thread: true`` BLAS/OpenMP pools and OpenCV run on one thread.
2. **Real photographs** (``real_data_dir``; default ``$RODEXP_SHARED_DIR/data/mbest_s1``, else
   ``<repo>/../shared/data/mbest_s1``; skipped with a logged note when missing): 100 masks of
   one cable with self-crossing loops, 896 x 672, mask input, ``real_n_points`` points.
   Without ground truth we measure ``coverage``: the fraction of the mask's skeleton pixels
   within ``coverage_px`` of the extracted polyline (mean and worst over the masks; the
   measure of issue 20), ``inside_frac`` (points within 1 px of the mask), loops and
   crossings found, the time per mask and failures.
3. **Real masks with gaps.** Each mask is cut by ``gap_cables`` other cables lying on top
   (smooth random curves 0.8-1.4 x the cable's width, crossing it at 25-90 deg, seeded): the
   cable's mask loses their pixels. Coverage of the cut mask's skeleton (``coverage``) and of
   the whole cable's skeleton (``coverage_whole``: the bridges across the gaps count), gaps
   bridged per mask, time.
4. **In the loop** (``loop_steps`` > 0): per extractor, ``loop_steps`` steps of a random
   motion of the sim backend (``loop_layout``) with ``observation: image``: the sim step
   with the render, the extraction through the loop's ``centerline_of`` (with the previous
   centerline), a PCA encoding and an R1 update + MPC command, timed apart (medians per
   step) and as ``loop_steps_per_s_<name>`` (steps / total time); the render alone is
   timed on the same shape once more (``loop_render_ms_<name>``). See ``_in_loop``.
5. Artifacts: ``bench_centerline.md`` (the tables, with the paper's Table 4 and mBEST's
   published figures beside ours), ``bench_centerline.json``, a figure of one frame per
   difficulty with the extracted curves.

Summary metrics: ``extract_ms_<name>`` and ``centerline_error_px_<name>`` on clean frames,
``extract_ms`` / ``centerline_error_px`` for the first extractor (DESIGN.md names), the same
per level as ``<metric>_<name>_<level>``, ``real_<measure>_<name>``,
``gaps_<measure>_<name>``, ``loop_steps_per_s_<name>`` and ``loop_<part>_ms_<name>``.
Timing depends on the machine and its load; it is logged, never asserted.
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rodexp.interfaces import ObservationError, Plugin
from rodexp.plugins.tasks.paper import TABLE4_S

__all__ = ["BenchCenterlineTask", "DIFFICULTIES", "MBEST_REFERENCE", "PAPER_TABLE4_S",
           "cut_mask", "gap_mask", "render_crossed", "sample_shapes"]

PAPER_TABLE4_S = TABLE4_S  # the paper's Table 4: s per frame, N = 50

# mBEST (Choi et al., RA-L 2023), run from its public code on this machine by the author of
# issue 20 (its longest path): skeleton coverage within 3 px, n_points = 200
MBEST_REFERENCE = {
    "mbest_s1": {"coverage": 0.997, "coverage_worst": 0.92, "ms": 22.0},
    "gaps": {"coverage": 0.738, "coverage_worst": 0.20},
    "simple": {"ordered_error_px": 1.00, "ordered_error_worst_px": 1.88, "ms": 6.2},
}

DIFFICULTIES: dict[str, dict[str, Any]] = {
    "clean": {},
    "noise": {"noise_sigma": 12.0},
    "blur_light": {"blur_sigma_px": 1.5, "gain": 0.75, "offset": 10.0, "light_gradient": 0.4},
    "clutter": {"clutter": 25, "noise_sigma": 5.0},
    "occlusion": {"occlusion": 0.12},
    "crossed": {},  # plus a second rod across the rod (render_crossed)
    "noise50": {"noise_sigma": 50.0},
    "clutter100": {"clutter": 100, "noise_sigma": 5.0},
    "occlusion30": {"occlusion": 0.3},
    "noise100": {"noise_sigma": 100.0},
    "noise150": {"noise_sigma": 150.0},
    "occlusion90": {"occlusion": 0.9},
    "clutter500": {"clutter": 500},
}


@dataclass
class BenchCenterlineConfig:
    extractors: list[str] = field(default_factory=lambda: ["som", "kmeans", "thinning"])
    n_frames: int = 20  # per difficulty level
    difficulties: list[str] = field(default_factory=lambda: list(DIFFICULTIES))
    layouts: list[str] = field(default_factory=lambda: ["paper_sim", "dual_arm"])
    seed: int | None = None  # None: the run's seed
    n_points: int = 50
    warmup: int = 2  # untimed calls per extractor before timing
    single_thread: bool = True
    wrong_px: float = 5.0  # an accepted centerline with a larger RMS ordered error: wrong
    real_data_dir: str = ""  # "": $RODEXP_SHARED_DIR/data/mbest_s1 or <repo>/../shared/...
    real_max_images: int = 100  # 0: skip the real photographs
    real_n_points: int = 200
    coverage_px: float = 3.0
    gap_cables: int = 2  # other cables laid over each real mask (0: no gap masks)
    loop_steps: int = 200  # in the loop: steps per extractor (0: skip)
    loop_layout: str = "paper_sim"
    plots: bool = True

    def validate(self) -> None:
        unknown = [d for d in self.difficulties if d not in DIFFICULTIES]
        if unknown:
            raise ValueError(f"difficulties: unknown difficulty {unknown}; allowed: "
                             f"{', '.join(DIFFICULTIES)}")
        if self.n_frames < 1 or not self.extractors or not self.difficulties:
            raise ValueError("n_frames must be >= 1; extractors and difficulties non-empty")
        if self.n_points < 2 or self.real_n_points < 2:
            raise ValueError(f"n_points and real_n_points must be >= 2, got {self.n_points}, "
                             f"{self.real_n_points}")
        if self.loop_steps < 0:
            raise ValueError(f"loop_steps must be >= 0, got {self.loop_steps}")
        if self.gap_cables < 0:
            raise ValueError(f"gap_cables must be >= 0, got {self.gap_cables}")


def sample_shapes(n: int, seed: int, layouts: list[str]) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` (centerline (100, 2) m, ends (2, 3)) pairs from random reachable gripper poses
    of the simulator, alternating over ``layouts``."""
    from rodexp.plugins.backends.sim import SimBackend

    out = []
    backends = {}
    for i in range(n):
        lay = layouts[i % len(layouts)]
        if lay not in backends:
            b = SimBackend(layout=lay)
            b.reset(seed=seed)
            backends[lay] = b
        b = backends[lay]
        rng = np.random.default_rng([seed, i])
        for _ in range(20):
            try:
                obs = b.move_to(b.sample_r(rng))
                break
            except Exception:  # noqa: BLE001 - an unreachable sample: draw again
                b.reset(seed=seed)
        else:  # pragma: no cover
            raise RuntimeError("sample_shapes: the simulator found no shape in 20 draws")
        out.append((np.asarray(obs.centerline, float).copy(), b.ends_from_r(b.r).copy()))
    for b in backends.values():
        b.close()
    return out


def render_crossed(cam: Any, c_m: np.ndarray, ends: np.ndarray, other_m: np.ndarray,
                   rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """A frame of the rod ``c_m`` with a second rod (``other_m``, a light blue cable, 1.5 x
    as thick) lying across its middle part: the second rod's shape, turned by a random
    angle and moved so that its middle lies on a random point of the rod's middle half."""
    import cv2

    img, info = cam.render(c_m, ends, rng=rng)
    uv = info["centerline_px"]
    o = cam.project(other_m)
    o = o - o.mean(axis=0)
    a = float(rng.uniform(0.0, np.pi))
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    p = uv[int(rng.integers(len(uv) // 4, 3 * len(uv) // 4))]
    o = o @ R.T + p
    thick = max(2, int(round(1.5 * info["rod_thickness_px"])))
    pts = np.round(o * 16).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(img, [pts], False, (215, 190, 150), thick, cv2.LINE_AA, 4)
    info = dict(info)
    info["crossed_px"] = o
    return img, info


def cut_mask(mask: np.ndarray, n_cables: int, rng: np.random.Generator,
             width: float | None = None) -> np.ndarray:
    """The bool cable ``mask`` with ``n_cables`` other cables lying on top: smooth random
    curves (quadratic Beziers across the frame), 0.8-1.4 x the cable's width thick, each
    through a random pixel of the cable's skeleton at 25-90 deg to it; their pixels are
    removed from the mask."""
    import cv2
    from skimage.morphology import skeletonize

    m = np.asarray(mask, bool)
    sk = np.column_stack(np.nonzero(skeletonize(m))[::-1]).astype(float)
    if len(sk) < 10 or n_cables <= 0:
        return m.copy()
    if width is None:
        width = float(m.sum()) / max(len(sk), 1)
    H, W = m.shape
    out = m.astype(np.uint8)
    for _ in range(n_cables):
        k = int(rng.integers(5, len(sk) - 5))
        p = sk[k]
        near = sk[np.linalg.norm(sk - p, axis=1) <= 2.0 * width]
        # local direction of the cable: principal axis of nearby skeleton pixels
        X = near - near.mean(axis=0)
        _, _, vt = np.linalg.svd(X if len(X) >= 2 else np.eye(2), full_matrices=False)
        t = vt[0]
        ang = float(rng.uniform(np.deg2rad(25), np.deg2rad(90))) * (1 if rng.random() < 0.5
                                                                   else -1)
        c, s = np.cos(ang), np.sin(ang)
        d = np.array([c * t[0] - s * t[1], s * t[0] + c * t[1]])
        L = float(np.hypot(H, W))
        a, b = p - L * d, p + L * d
        bend = rng.normal(0.0, 0.15 * L) * np.array([-d[1], d[0]])
        q = np.linspace(0.0, 1.0, 200)[:, None]
        # a quadratic Bezier through p at q = 0.5, bulging by ``bend``
        curve = (1 - q) ** 2 * (a - bend) + 2 * (1 - q) * q * (p + bend) + q**2 * (b - bend)
        thick = max(2, int(round(float(rng.uniform(0.8, 1.4)) * width)))
        pts = np.round(curve * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [pts], False, 0, thick, cv2.LINE_8, 4)
    return out > 0


def gap_mask(mask: np.ndarray, n_cables: int, seed: int, k: int) -> np.ndarray:
    """The gap section's mask ``k``: the real ``mask`` cut by ``n_cables`` cables
    (:func:`cut_mask`, as wide as the cable), with the bench's seeds (``task.seed`` =
    ``seed``); ``scripts/compare_centerline --sets gaps`` uses the same masks."""
    return cut_mask(mask, n_cables, np.random.default_rng([seed, 7, k]))


def real_dir(cfg_dir: str) -> Path | None:
    """The folder of the real photographs, or None when it does not exist."""
    cands = []
    if cfg_dir:
        cands.append(Path(cfg_dir).expanduser())
    else:
        env = os.environ.get("RODEXP_SHARED_DIR")
        if env:
            cands.append(Path(env) / "data" / "mbest_s1")
        repo = Path(__file__).resolve().parents[2]
        cands.append(repo.parent / "shared" / "data" / "mbest_s1")
        cands.append(Path.cwd().parent / "shared" / "data" / "mbest_s1")
    for c in cands:
        if (c / "masks").is_dir():
            return c
    return None


@contextlib.contextmanager
def _single_thread(on: bool):
    if not on:
        yield
        return
    import cv2
    from threadpoolctl import threadpool_limits

    n = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with threadpool_limits(1):
            yield
    finally:
        cv2.setNumThreads(n)


def _timed(fn, *args, **kw):
    t0, c0 = time.perf_counter(), time.thread_time()
    c = fn(*args, **kw)
    return c, 1e3 * (time.perf_counter() - t0), 1e3 * (time.thread_time() - c0)


#: the reference workload of :func:`_reference_ms`: fixed data
_REF = np.linspace(0.0, 1.0, 64 * 64).reshape(64, 64)


def _reference_ms() -> float:
    """Milliseconds of a fixed workload of small NumPy calls and Python loops, the mix the
    extractors run (about 1 ms on the development machine): timed beside each real mask,
    its median (``real_ref_ms_<name>``) shows how fast the machine ran while that
    extractor was timed. A shared machine's slow phase moves both figures; compare runs by
    ``real_ms / real_ref_ms``, not by ``real_ms`` alone."""
    t0 = time.perf_counter()
    x = _REF
    acc = 0.0
    for _ in range(12):
        x = np.sort(x * 1.0001 + 0.5, axis=1) % 1.0
        acc += sum(float(v) for v in x[0])
        acc += float(np.median(x[:, :8]))
    return 1e3 * (time.perf_counter() - t0)


def _stat(values: list[float], fn=np.mean) -> float:
    return float(fn(values)) if values else float("nan")


def _random_move(b: Any, rng: np.random.Generator, scale: np.ndarray) -> tuple[Any, np.ndarray]:
    """One move of a random motion: each DOF uniform in +-scale / 2 (the other way when
    the backend refuses it). Returns (observation, u)."""
    u = 0.5 * scale * rng.uniform(-1.0, 1.0, len(scale))
    try:
        return b.apply(u), u
    except Exception:  # noqa: BLE001 - an unreachable move: the other way
        return b.apply(-u), -u


def _coverage(sk: np.ndarray, c: np.ndarray, px: float) -> float:
    from rodexp.plugins.centerline import ordering

    if not len(sk):
        return float("nan")
    return float(np.mean(ordering.polyline_distance(sk, c) <= px))


class BenchCenterlineTask(Plugin):
    """Benchmark of the centerline extractors; see the module docstring."""

    Config = BenchCenterlineConfig

    def run(self, ctx: Any) -> dict[str, float]:
        from rodexp import registry

        tc: BenchCenterlineConfig = self.cfg
        tc.validate()
        seed = int(ctx.seed if tc.seed is None else tc.seed)
        t_start = time.perf_counter()
        shapes = sample_shapes(tc.n_frames, seed, list(tc.layouts))
        extractors = {n: registry.create("centerline", n, n_points=tc.n_points)
                      for n in tc.extractors}
        examples: dict[str, Any] = {}
        with _single_thread(tc.single_thread):
            rows = self._synthetic(extractors, shapes, seed, tc, examples)
            real_ex = {n: registry.create("centerline", n, n_points=tc.real_n_points)
                       for n in tc.extractors}
            real = self._real(ctx, real_ex, tc, seed)
            loop = self._in_loop(tc, seed)
        metrics: dict[str, float] = {}
        for name, per in rows.items():
            for level, r in per.items():
                for k in ("extract_ms", "extract_cpu_ms", "centerline_error_px",
                          "ordered_error_px", "ordered_error_worst_px", "failures", "wrong"):
                    metrics[f"{k}_{name}_{level}"] = r[k]
            base = per.get("clean") or next(iter(per.values()))
            metrics[f"extract_ms_{name}"] = base["extract_ms"]
            metrics[f"centerline_error_px_{name}"] = base["centerline_error_px"]
        first = tc.extractors[0]
        metrics["extract_ms"] = metrics[f"extract_ms_{first}"]
        metrics["centerline_error_px"] = metrics[f"centerline_error_px_{first}"]
        for part, prefix in (("per_extractor", "real"), ("gaps", "gaps")):
            for name, r in real.get(part, {}).items():
                for k, v in r.items():
                    metrics[f"{prefix}_{k}_{name}"] = v
        for name, r in loop.items():
            metrics[f"loop_steps_per_s_{name}"] = r["steps_per_s"]
            metrics[f"loop_cpu_steps_per_s_{name}"] = r["cpu_steps_per_s"]
            for k in ("step_ms", "render_ms", "observe_ms", "encode_ms", "control_ms"):
                metrics[f"loop_{k}_{name}"] = r[k]
            metrics[f"loop_bad_frames_{name}"] = r["bad_frames"]
        ctx.log_text(self._markdown(rows, real, tc, loop), "bench_centerline.md")
        ctx.log_dict({"synthetic": rows, "real": real, "loop": loop, "seed": seed,
                      "mbest_reference": MBEST_REFERENCE,
                      "difficulties": {d: DIFFICULTIES[d] for d in tc.difficulties}},
                     "bench_centerline.json")
        if tc.plots and examples:
            self._plot(ctx, examples)
        metrics["time_s"] = time.perf_counter() - t_start
        return metrics

    # ---------------------------------------------------------------------- rendered
    def _synthetic(self, extractors: dict, shapes: list, seed: int,
                   tc: BenchCenterlineConfig, examples: dict) -> dict:
        from rodexp.plugins.backends.sim.camera import Camera
        from rodexp.plugins.centerline import ordering

        rows: dict[str, dict[str, dict[str, float]]] = {}
        for li, level in enumerate(tc.difficulties):
            cam = Camera(**DIFFICULTIES[level])
            frames = []
            for i, (c_m, ends) in enumerate(shapes):
                rng = np.random.default_rng([seed, li, i])
                if level == "crossed":
                    other = shapes[(i + 1) % len(shapes)][0]
                    frames.append(render_crossed(cam, c_m, ends, other, rng))
                else:
                    frames.append(cam.render(c_m, ends, rng=rng))
            for name, ex in extractors.items():
                for w in range(min(tc.warmup, len(frames))):
                    with contextlib.suppress(ObservationError):
                        ex.reset()
                        ex.extract(frames[w][0])
                ms, cpu, err, oerr, fails, wrong = [], [], [], [], 0, 0
                for img, info in frames:
                    gt = info["centerline_px"]
                    obs_info = {"reference_px": info["markers_px"][0],
                                "markers_px": info["markers_px"],
                                "rod_length_px": float(ordering.arc_length(gt)[-1])}
                    ex.reset()  # independent frames: no learned length, no previous
                    try:
                        c, t_ms, c_ms = _timed(ex.observe, img, obs_info)
                    except ObservationError:
                        fails += 1
                        continue
                    g = ordering.resample(gt, tc.n_points)
                    d = np.linalg.norm(c - g, axis=1)
                    if float(np.sqrt(np.mean(d * d))) > tc.wrong_px:
                        wrong += 1
                    ms.append(t_ms)
                    cpu.append(c_ms)
                    err.append(float(ordering.polyline_distance(c, gt).mean()))
                    oerr.append(float(d.mean()))
                    if level not in examples or name not in examples[level][2]:
                        examples.setdefault(level, (img, gt, {}))[2][name] = c
                rows.setdefault(name, {})[level] = {
                    "extract_ms": _stat(ms, np.median),
                    "extract_cpu_ms": _stat(cpu, np.median),
                    "centerline_error_px": _stat(err),
                    "ordered_error_px": _stat(oerr),
                    "ordered_error_worst_px": _stat(oerr, np.max),
                    "failures": float(fails),
                    "wrong": float(wrong),
                    "frames": float(len(frames)),
                }
        return rows

    # ---------------------------------------------------------------------- real
    def _real(self, ctx: Any, extractors: dict, tc: BenchCenterlineConfig, seed: int) -> dict:
        if tc.real_max_images <= 0:
            return {"note": "skipped (real_max_images = 0)"}
        d = real_dir(tc.real_data_dir)
        if d is None:
            note = (f"real photographs not found (real_data_dir={tc.real_data_dir!r}, "
                    "RODEXP_SHARED_DIR, <repo>/../shared/data/mbest_s1): skipped")
            ctx.log_text(note + "\n", "bench_centerline_real_note.txt")
            ctx.set_tag("rodexp.bench_centerline.real", "missing")
            return {"note": note}
        import cv2
        from skimage.morphology import skeletonize

        files = sorted((d / "masks").glob("*.png"),
                       key=lambda p: (len(p.stem), p.stem))[: tc.real_max_images]
        data = []
        for k, f in enumerate(files):
            m = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            if m is None:
                continue
            m = m > 0
            sk = np.column_stack(np.nonzero(skeletonize(m))[::-1]).astype(float)
            outside = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 3)
            cut = sk_cut = None
            if tc.gap_cables > 0:
                cut = gap_mask(m, tc.gap_cables, seed, k)
                sk_cut = np.column_stack(np.nonzero(skeletonize(cut))[::-1]).astype(float)
            data.append((f.name, m, sk, outside, cut, sk_cut))
        per, gaps, worst = {}, {}, {}
        for name, ex in extractors.items():
            for w in range(min(tc.warmup, len(data))):
                with contextlib.suppress(ObservationError):
                    ex.extract(data[w][1])
            inside, cover, loops, cross, ms, cpu, fails = [], [], [], [], [], [], 0
            ref: list[float] = []
            g_cov, g_whole, g_bridged, g_ms, g_cpu, g_fails = [], [], [], [], [], 0
            for _name, m, sk, outside, cut, sk_cut in data:
                ref.append(_reference_ms())
                ex.reset()
                try:
                    c, t_ms, c_ms = _timed(ex.extract, m)
                    ij = np.clip(np.round(c).astype(int), 0, [m.shape[1] - 1, m.shape[0] - 1])
                    inside.append(float(np.mean(outside[ij[:, 1], ij[:, 0]] <= 1.0)))
                    cover.append(_coverage(sk, c, tc.coverage_px))
                    li = ex.last_info_
                    loops.append(float(li.get("loops_found", 0)))
                    cross.append(float(li.get("crossings_resolved", 0)))
                    ms.append(t_ms)
                    cpu.append(c_ms)
                except ObservationError:
                    fails += 1
                    cover.append(0.0)
                if cut is None:
                    continue
                ex.reset()
                try:
                    c, t_ms, c_ms = _timed(ex.extract, cut)
                    g_cov.append(_coverage(sk_cut, c, tc.coverage_px))
                    g_whole.append(_coverage(sk, c, tc.coverage_px))
                    g_bridged.append(float(ex.last_info_.get("gaps_bridged", 0)))
                    g_ms.append(t_ms)
                    g_cpu.append(c_ms)
                except ObservationError:
                    g_fails += 1
                    g_cov.append(0.0)
                    g_whole.append(0.0)
            per[name] = {
                "inside_frac": _stat(inside),
                "coverage": _stat(cover),
                "coverage_worst": _stat(cover, np.min),
                "loops": _stat(loops),
                "crossings": _stat(cross),
                "ms": _stat(ms, np.median),
                "cpu_ms": _stat(cpu, np.median),
                "ref_ms": _stat(ref, np.median),
                "failures": float(fails),
            }
            if cover:
                worst[name] = data[int(np.argmin(cover))][0]
            if g_cov:
                gaps[name] = {
                    "coverage": _stat(g_cov),
                    "coverage_worst": _stat(g_cov, np.min),
                    "coverage_whole": _stat(g_whole),
                    "coverage_whole_worst": _stat(g_whole, np.min),
                    "gaps_bridged": _stat(g_bridged),
                    "ms": _stat(g_ms, np.median),
                    "cpu_ms": _stat(g_cpu, np.median),
                    "failures": float(g_fails),
                }
        shape = data[0][1].shape if data else (0, 0)
        return {"dir": str(d), "n_images": len(data), "image_shape": list(shape),
                "per_extractor": per, "gaps": gaps, "worst_mask": worst}

    # ---------------------------------------------------------------------- loop
    def _in_loop(self, tc: BenchCenterlineConfig, seed: int) -> dict:
        """Vision in the loop: ``loop_steps`` steps of a random motion (1 cm / 0.05 rad
        moves, each DOF uniform in +-half of that) of the sim backend with
        ``observation: image``, per extractor. Per step, timed apart: the sim step with the
        render (``apply``), the render alone (``render_ms``: the camera on the same shape
        again, for the split), the extraction (``observe`` through ``loop.centerline_of``,
        the loop's own call, with the previous centerline), the encoding (PCA, p = 4,
        fitted on the first 30 extracted centerlines, untimed) and the control (an R1
        update and an MPC command). ``steps_per_s`` = steps / (sum of the per-step times
        less the separate render); ``cpu_steps_per_s`` the same from this thread's CPU time
        (less sensitive to other load on the machine). Bad frames (ObservationError) count
        as steps."""
        if tc.loop_steps <= 0:
            return {}
        from rodexp import registry
        from rodexp.loop import centerline_of
        from rodexp.plugins.backends.sim import SimBackend

        out: dict[str, dict[str, float]] = {}
        for name in tc.extractors:
            ex = registry.create("centerline", name, n_points=tc.n_points)
            b = SimBackend(layout=tc.loop_layout, observation="image")
            rng = np.random.default_rng([seed, 11])
            obs = b.reset(seed=seed)
            scale = np.where(np.asarray(b.dof_is_angular, bool), 0.05, 0.01)

            prev, train = None, []
            for _ in range(30):  # untimed: the features' training frames
                obs, _u = _random_move(b, rng, scale)
                with contextlib.suppress(ObservationError):
                    prev = centerline_of(obs, ex, prev)
                    train.append(prev.reshape(-1))
            feat = registry.create("features", "pca", p=4).fit(np.asarray(train))
            est = registry.create("estimator", "r1")
            est.reset(np.random.default_rng([seed, 12]).normal(0.0, 1.0, (4, len(scale))))
            ctrl = registry.create("controller", "mpc")
            s_prev = feat.encode(prev)
            s_star = s_prev + 1.0
            t = {k: [] for k in ("step", "render", "observe", "encode", "control")}
            bad, cpu = 0, 0.0
            for _ in range(tc.loop_steps):
                c0 = time.thread_time()
                t0 = time.perf_counter()
                obs, u = _random_move(b, rng, scale)
                t1 = time.perf_counter()
                try:
                    c = centerline_of(obs, ex, prev)
                except ObservationError:
                    bad += 1
                    c = prev
                t2 = time.perf_counter()
                s_k = feat.encode(c)
                t3 = time.perf_counter()
                J = est.update(np.asarray(obs.info.get("u_applied", u)), s_k - s_prev)
                ctrl.command(s_k, s_star, J)
                t4 = time.perf_counter()
                cpu += time.thread_time() - c0
                b.camera_.render(b.sol_.points, b.ends_, rng=np.random.default_rng(0))
                t5 = time.perf_counter()
                for k, dt in (("step", t1 - t0), ("observe", t2 - t1), ("encode", t3 - t2),
                              ("control", t4 - t3), ("render", t5 - t4)):
                    t[k].append(1e3 * dt)
                prev, s_prev = c, s_k
            b.close()
            total = sum(sum(t[k]) for k in ("step", "observe", "encode", "control"))
            out[name] = {f"{k}_ms": float(np.median(v)) for k, v in t.items()}
            out[name]["steps_per_s"] = 1e3 * tc.loop_steps / max(total, 1e-9)
            out[name]["cpu_steps_per_s"] = tc.loop_steps / max(cpu, 1e-9)
            out[name]["bad_frames"] = float(bad)
        return out

    # ---------------------------------------------------------------------- report
    @staticmethod
    def _markdown(rows: dict, real: dict, tc: BenchCenterlineConfig,
                  loop: dict | None = None) -> str:
        names = list(rows)
        lines = [
            "# bench_centerline",
            "",
            f"Rendered 640 x 480 frames, N = {tc.n_points}, {tc.n_frames} frames per level; "
            "times per frame (whole pipeline from the BGR frame, plausibility checks "
            f"included); single thread: {tc.single_thread}. failures: frames rejected "
            f"(bad frames in the loop); wrong: frames accepted with an RMS ordered error "
            f"above {tc.wrong_px:g} px (silently wrong).",
            "",
            "| extractor | level | median ms | median CPU ms | mean error px | "
            "ordered error px (mean / worst) | failures | wrong | paper Table 4 |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for name, per in rows.items():
            paper = PAPER_TABLE4_S.get(name)
            ptxt = f"{paper:.2f} s ({1e3 * paper:.0f} ms)" if paper else "-"
            for level, r in per.items():
                lines.append(
                    f"| {name} | {level} | {r['extract_ms']:.2f} | {r['extract_cpu_ms']:.2f} | "
                    f"{r['centerline_error_px']:.3f} | {r['ordered_error_px']:.3f} / "
                    f"{r['ordered_error_worst_px']:.2f} | "
                    f"{int(r['failures'])}/{int(r['frames'])} | {int(r['wrong'])} | "
                    f"{ptxt if level == 'clean' else ''} |"
                )
        if loop:
            lines += ["", f"## In the loop ({tc.loop_layout}, {tc.loop_steps} steps of a random "
                      "motion, sim backend with the camera; medians per step)", "",
                      "| extractor | steps/s (wall) | steps/s (CPU) | sim step + render ms | "
                      "of it render ms | observe ms | encode ms | control ms | bad frames |",
                      "|---|---|---|---|---|---|---|---|---|"]
            for n, r in loop.items():
                lines.append(f"| {n} | {r['steps_per_s']:.0f} | {r['cpu_steps_per_s']:.0f} | "
                             f"{r['step_ms']:.2f} | "
                             f"{r['render_ms']:.2f} | {r['observe_ms']:.2f} | "
                             f"{r['encode_ms']:.3f} | {r['control_ms']:.3f} | "
                             f"{int(r['bad_frames'])} |")
        lines += ["", "## Real cables: the issue 20 table", ""]
        if "per_extractor" not in real:
            lines.append(real.get("note", "skipped"))
            return "\n".join(lines) + "\n"
        per, gaps = real["per_extractor"], real.get("gaps", {})
        mb = MBEST_REFERENCE
        lines += [
            f"Skeleton coverage: the fraction of the mask's skeleton pixels within "
            f"{tc.coverage_px:g} px of the one ordered path (n_points = {tc.real_n_points}), "
            f"mean (worst) over {real['n_images']} masks of {real['image_shape'][1]} x "
            f"{real['image_shape'][0]} px from `{real['dir']}`; ms: median per mask (wall, "
            "then CPU). The machine's speed meanwhile, a fixed reference workload timed "
            "beside each mask (median ms; a shared machine's slow phase raises it with the "
            "extractors'): " + ", ".join(
                f"{n} {per[n].get('ref_ms', float('nan')):.2f}" for n in names) + ".",
            "",
            "| data | mBEST (published, its longest path) | " + " | ".join(
                f"rodexp {n}" for n in names) + " |",
            "|---|---|" + "---|" * len(names),
            "| mbest_s1 (one cable, self-crossing loops) | "
            f"{mb['mbest_s1']['coverage']:.3f} (worst {mb['mbest_s1']['coverage_worst']:.2f}), "
            f"{mb['mbest_s1']['ms']:.0f} ms | " + " | ".join(
                f"{per[n]['coverage']:.3f} (worst {per[n]['coverage_worst']:.2f}), "
                f"{per[n]['ms']:.1f} / {per[n]['cpu_ms']:.1f} ms" for n in names) + " |",
        ]
        if gaps:
            lines.append(
                f"| mbest_s1 cut by {tc.gap_cables} other cables (gaps) | "
                f"{mb['gaps']['coverage']:.3f} (worst {mb['gaps']['coverage_worst']:.2f}) * | "
                + " | ".join(f"{gaps[n]['coverage']:.3f} (worst {gaps[n]['coverage_worst']:.2f})"
                             f"; whole cable {gaps[n]['coverage_whole']:.3f} (worst "
                             f"{gaps[n]['coverage_whole_worst']:.2f}); "
                             f"{gaps[n]['gaps_bridged']:.1f} gaps bridged, "
                             f"{gaps[n]['ms']:.1f} ms" for n in names) + " |")
        if "clean" in next(iter(rows.values())):
            s = mb["simple"]
            lines.append(
                "| simple cables, ordered error (mean / worst px) | "
                f"{s['ordered_error_px']:.2f} / {s['ordered_error_worst_px']:.2f}, "
                f"{s['ms']:.1f} ms ** | " + " | ".join(
                    f"{rows[n]['clean']['ordered_error_px']:.2f} / "
                    f"{rows[n]['clean']['ordered_error_worst_px']:.2f}, "
                    f"{rows[n]['clean']['extract_ms']:.1f} ms" for n in names) + " |")
        lines += [
            "",
            "mBEST's figures are the published reference values of issue 20 (mBEST run from "
            "its public code on this machine on the same mbest_s1 masks). * Its gap figure was "
            "measured on masks of one cable partly covered by another made for the issue, not "
            "on the cut masks above. ** Its simple-cable figure is against hand-made "
            "centerlines of real cables, which are not in the data folder; ours is on the "
            "clean rendered frames against their true centerlines.",
            "",
            "| extractor | inside mask | loops / mask | crossings resolved / mask | failures "
            "| worst mask |",
            "|---|---|---|---|---|---|",
        ]
        for n in names:
            r = per[n]
            lines.append(f"| {n} | {r['inside_frac']:.3f} | {r['loops']:.2f} | "
                         f"{r['crossings']:.2f} | {int(r['failures'])} | "
                         f"{real.get('worst_mask', {}).get(n, '-')} |")
        return "\n".join(lines) + "\n"

    @staticmethod
    def _plot(ctx: Any, examples: dict) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        n = len(examples)
        fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.6), squeeze=False)
        for ax, (level, (img, gt, curves)) in zip(axes[0], examples.items(), strict=False):
            ax.imshow(img[..., ::-1])
            ax.plot(gt[:, 0], gt[:, 1], "k-", lw=0.8, label="truth")
            for name, c in curves.items():
                ax.plot(c[:, 0], c[:, 1], ".-", ms=2, lw=0.6, label=name)
            ax.set_title(level)
            ax.set_axis_off()
        axes[0][0].legend(fontsize=7, loc="lower left")
        fig.tight_layout()
        ctx.log_figure(fig, "bench_centerline_examples.png")
        plt.close(fig)
