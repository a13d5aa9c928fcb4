"""Task ``bench_centerline``: speed and accuracy of the centerline extractors (Table 4 and beyond).

1. **Rendered frames.** ``n_frames`` rod shapes are drawn once from the simulator (random
   reachable gripper poses, alternating over ``layouts``), each rendered by the sim camera
   (``rodexp.plugins.backends.sim.camera``) at every difficulty level of ``difficulties``:
   ``clean``; ``noise`` (Gaussian pixel noise, sigma 12); ``blur_light`` (blur sigma 1.5 px,
   gain 0.75, offset +10, a 40 % brightness gradient); ``clutter`` (25 random blobs and lines,
   half of them dark like the rod, plus noise 5); ``occlusion`` (a rectangle hiding 12 % of
   the rod in its middle part). The same shapes are used at every level.
   Every extractor runs on every frame (BGR input, the whole pipeline: markers, ROI, mask,
   curve, ordering, resampling). The robot knows roughly where gripper 0 is, so the first
   marker is given as ``reference_px`` (the curve starts at end 0).
   Per extractor and level: median ``extract_ms`` (wall) and ``extract_cpu_ms`` (this
   thread's CPU time, less sensitive to other load on the machine), mean
   ``centerline_error_px`` (mean distance of the extracted points to the ground-truth pixel
   polyline), mean ``ordered_error_px`` (mean distance between the i-th extracted point and
   the i-th of N equidistant ground-truth points) and the number of frames that failed with
   ObservationError. With ``single_thread: true`` BLAS/OpenMP pools and OpenCV run on one
   thread (small per-frame work only pays thread overhead otherwise).
2. **Real photographs** (``real_data_dir``; default ``$RODEXP_SHARED_DIR/data/mbest_s1``, else
   ``<repo>/../shared/data/mbest_s1``; skipped with a logged note when missing). The masks
   (``masks/*.png``) go in as mask input; without ground truth we measure ``inside_frac``
   (extracted points within 1 px of the mask), ``coverage`` (fraction of the mask's skeleton
   pixels within ``coverage_px`` of the extracted polyline), ``loops`` (mean loops found per
   image), ``self_crossing_frac`` and the time.
3. Artifacts: ``bench_centerline.md`` (both tables, with the paper's Table 4 beside ours:
   thinning 1.68 s, CL 0.98 s, SOM 0.38 s per frame), ``bench_centerline.json``, a figure of
   one frame per difficulty with the extracted curves.

Summary metrics: ``extract_ms_<name>`` and ``centerline_error_px_<name>`` on clean frames,
``extract_ms`` / ``centerline_error_px`` for the first extractor (DESIGN.md names), the same
per level as ``<metric>_<name>_<level>``, and ``real_<measure>_<name>``. Timing depends on
the machine and its load; it is logged, never asserted.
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

__all__ = ["BenchCenterlineTask", "DIFFICULTIES", "PAPER_TABLE4_S", "sample_shapes"]

PAPER_TABLE4_S = {"thinning": 1.68, "kmeans": 0.98, "som": 0.38}  # s per frame, N = 50

DIFFICULTIES: dict[str, dict[str, Any]] = {
    "clean": {},
    "noise": {"noise_sigma": 12.0},
    "blur_light": {"blur_sigma_px": 1.5, "gain": 0.75, "offset": 10.0, "light_gradient": 0.4},
    "clutter": {"clutter": 25, "noise_sigma": 5.0},
    "occlusion": {"occlusion": 0.12},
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
    real_data_dir: str = ""  # "": $RODEXP_SHARED_DIR/data/mbest_s1 or <repo>/../shared/...
    real_max_images: int = 100  # 0: skip the real photographs
    coverage_px: float = 5.0
    plots: bool = True

    def validate(self) -> None:
        unknown = [d for d in self.difficulties if d not in DIFFICULTIES]
        if unknown:
            raise ValueError(f"unknown difficulty {unknown}; allowed: {', '.join(DIFFICULTIES)}")
        if self.n_frames < 1 or not self.extractors or not self.difficulties:
            raise ValueError("n_frames must be >= 1; extractors and difficulties non-empty")
        if self.n_points < 2:
            raise ValueError(f"n_points must be >= 2, got {self.n_points}")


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


def _timed(ex, image, ref=None):
    t0, c0 = time.perf_counter(), time.thread_time()
    c = ex.extract(image, reference_px=ref)
    return c, 1e3 * (time.perf_counter() - t0), 1e3 * (time.thread_time() - c0)


class BenchCenterlineTask(Plugin):
    """Benchmark of the centerline extractors; see the module docstring."""

    Config = BenchCenterlineConfig

    def run(self, ctx: Any) -> dict[str, float]:
        from rodexp import registry
        from rodexp.plugins.backends.sim.camera import Camera
        from rodexp.plugins.centerline import ordering

        tc: BenchCenterlineConfig = self.cfg
        tc.validate()
        seed = int(ctx.seed if tc.seed is None else tc.seed)
        t_start = time.perf_counter()
        shapes = sample_shapes(tc.n_frames, seed, list(tc.layouts))
        extractors = {n: registry.create("centerline", n, n_points=tc.n_points)
                      for n in tc.extractors}
        rows: dict[str, dict[str, dict[str, float]]] = {}
        examples: dict[str, Any] = {}
        with _single_thread(tc.single_thread):
            for li, level in enumerate(tc.difficulties):
                cam = Camera(**DIFFICULTIES[level])
                frames = []
                for i, (c_m, ends) in enumerate(shapes):
                    img, info = cam.render(c_m, ends, rng=np.random.default_rng([seed, li, i]))
                    frames.append((img, info))
                for name, ex in extractors.items():
                    for w in range(min(tc.warmup, len(frames))):
                        with contextlib.suppress(ObservationError):
                            ex.extract(frames[w][0])
                    ms, cpu, err, oerr, fails = [], [], [], [], 0
                    for img, info in frames:
                        gt = info["centerline_px"]
                        try:
                            c, t_ms, c_ms = _timed(ex, img, info["markers_px"][0])
                        except ObservationError:
                            fails += 1
                            continue
                        ms.append(t_ms)
                        cpu.append(c_ms)
                        err.append(float(ordering.polyline_distance(c, gt).mean()))
                        g = ordering.resample(gt, tc.n_points)
                        oerr.append(float(np.linalg.norm(c - g, axis=1).mean()))
                        if level not in examples or name not in examples[level][2]:
                            examples.setdefault(level, (img, gt, {}))[2][name] = c
                    rows.setdefault(name, {})[level] = {
                        "extract_ms": float(np.median(ms)) if ms else float("nan"),
                        "extract_cpu_ms": float(np.median(cpu)) if cpu else float("nan"),
                        "centerline_error_px": float(np.mean(err)) if err else float("nan"),
                        "ordered_error_px": float(np.mean(oerr)) if oerr else float("nan"),
                        "failures": float(fails),
                        "frames": float(len(frames)),
                    }
            real = self._real(ctx, extractors, tc)
        metrics: dict[str, float] = {}
        for name, per in rows.items():
            for level, r in per.items():
                for k in ("extract_ms", "extract_cpu_ms", "centerline_error_px",
                          "ordered_error_px", "failures"):
                    metrics[f"{k}_{name}_{level}"] = r[k]
            base = per.get("clean") or next(iter(per.values()))
            metrics[f"extract_ms_{name}"] = base["extract_ms"]
            metrics[f"centerline_error_px_{name}"] = base["centerline_error_px"]
        first = tc.extractors[0]
        metrics["extract_ms"] = metrics[f"extract_ms_{first}"]
        metrics["centerline_error_px"] = metrics[f"centerline_error_px_{first}"]
        for name, r in real.get("per_extractor", {}).items():
            for k, v in r.items():
                metrics[f"real_{k}_{name}"] = v
        ctx.log_text(self._markdown(rows, real, tc), "bench_centerline.md")
        ctx.log_dict({"synthetic": rows, "real": real, "seed": seed,
                      "difficulties": {d: DIFFICULTIES[d] for d in tc.difficulties}},
                     "bench_centerline.json")
        if tc.plots and examples:
            self._plot(ctx, examples)
        metrics["time_s"] = time.perf_counter() - t_start
        return metrics

    def _real(self, ctx: Any, extractors: dict, tc: BenchCenterlineConfig) -> dict:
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

        from rodexp.plugins.centerline import ordering

        files = sorted((d / "masks").glob("*.png"),
                       key=lambda p: (len(p.stem), p.stem))[: tc.real_max_images]
        data = []
        for f in files:
            m = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            if m is None:
                continue
            m = m > 0
            sk = np.column_stack(np.nonzero(skeletonize(m))[::-1]).astype(float)
            outside = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 3)
            data.append((m, sk, outside))
        per = {}
        for name, ex in extractors.items():
            inside, cover, loops, cross, ms, cpu, fails = [], [], [], [], [], [], 0
            for m, sk, outside in data:
                try:
                    c, t_ms, c_ms = _timed(ex, m)
                except ObservationError:
                    fails += 1
                    continue
                ij = np.clip(np.round(c).astype(int), 0, [m.shape[1] - 1, m.shape[0] - 1])
                inside.append(float(np.mean(outside[ij[:, 1], ij[:, 0]] <= 1.0)))
                if len(sk):
                    cover.append(float(np.mean(ordering.polyline_distance(sk, c)
                                               <= tc.coverage_px)))
                li = ex.last_info_
                loops.append(float(li.get("loops_found", 0)))
                cross.append(float(bool(li.get("self_crossing", False))))
                ms.append(t_ms)
                cpu.append(c_ms)
            per[name] = {
                "inside_frac": float(np.mean(inside)) if inside else float("nan"),
                "coverage": float(np.mean(cover)) if cover else float("nan"),
                "loops": float(np.mean(loops)) if loops else float("nan"),
                "self_crossing_frac": float(np.mean(cross)) if cross else float("nan"),
                "ms": float(np.median(ms)) if ms else float("nan"),
                "cpu_ms": float(np.median(cpu)) if cpu else float("nan"),
                "failures": float(fails),
            }
        shape = data[0][0].shape if data else (0, 0)
        return {"dir": str(d), "n_images": len(data), "image_shape": list(shape),
                "per_extractor": per}

    @staticmethod
    def _markdown(rows: dict, real: dict, tc: BenchCenterlineConfig) -> str:
        lines = [
            "# bench_centerline",
            "",
            f"Rendered 640 x 480 frames, N = {tc.n_points}, {tc.n_frames} frames per level; "
            "times per frame (whole pipeline from the BGR frame); single thread: "
            f"{tc.single_thread}.",
            "",
            "| extractor | level | median ms | median CPU ms | mean error px | "
            "ordered error px | failures | paper Table 4 |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for name, per in rows.items():
            paper = PAPER_TABLE4_S.get(name)
            ptxt = f"{paper:.2f} s ({1e3 * paper:.0f} ms)" if paper else "-"
            for level, r in per.items():
                lines.append(
                    f"| {name} | {level} | {r['extract_ms']:.2f} | {r['extract_cpu_ms']:.2f} | "
                    f"{r['centerline_error_px']:.3f} | {r['ordered_error_px']:.3f} | "
                    f"{int(r['failures'])}/{int(r['frames'])} | "
                    f"{ptxt if level == 'clean' else ''} |"
                )
        lines += ["", "## Real photographs (mBEST S1 masks, mask input, no ground truth)", ""]
        if "per_extractor" not in real:
            lines.append(real.get("note", "skipped"))
        else:
            lines.append(f"{real['n_images']} masks of {real['image_shape'][1]} x "
                         f"{real['image_shape'][0]} px from `{real['dir']}`; coverage = "
                         f"skeleton pixels within {tc.coverage_px:g} px of the curve.")
            lines += ["", "| extractor | inside mask | skeleton coverage | loops / image | "
                      "self-crossing flagged | median ms | median CPU ms | failures |",
                      "|---|---|---|---|---|---|---|---|"]
            for name, r in real["per_extractor"].items():
                lines.append(
                    f"| {name} | {r['inside_frac']:.3f} | {r['coverage']:.3f} | "
                    f"{r['loops']:.2f} | {r['self_crossing_frac']:.2f} | {r['ms']:.2f} | "
                    f"{r['cpu_ms']:.2f} | {int(r['failures'])} |"
                )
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
