"""The bench_centerline task on a tiny workload (no timing asserted), with a stand-in context."""

import json
from pathlib import Path

import numpy as np
import pytest

from rodexp import registry
from rodexp.plugins.tasks.bench_centerline import real_dir, sample_shapes


class Ctx:
    def __init__(self, root: Path):
        self.seed = 0
        self.run_dir = root
        self.texts, self.tags = {}, {}

    def log_text(self, text, filename):
        self.texts[filename] = text
        (self.run_dir / filename).write_text(text)

    def log_dict(self, obj, filename):
        (self.run_dir / filename).write_text(json.dumps(obj, default=float))

    def log_figure(self, fig, filename):
        fig.savefig(self.run_dir / filename)

    def set_tag(self, key, value):
        self.tags[key] = value

    def log_metric(self, *a, **k):
        pass

    def log_metrics(self, *a, **k):
        pass


def test_sample_shapes_are_seeded():
    a = sample_shapes(2, 3, ["paper_sim", "dual_arm"])
    b = sample_shapes(2, 3, ["paper_sim", "dual_arm"])
    assert len(a) == 2 and a[0][0].shape == (100, 2) and a[0][1].shape == (2, 3)
    np.testing.assert_array_equal(a[1][0], b[1][0])


@pytest.mark.parametrize("real", [0, 2])
def test_bench_runs_and_reports(tmp_path, real):
    if real and real_dir("") is None:
        pytest.skip("shared photographs not available")
    task = registry.create("task", "bench_centerline", n_frames=2, real_max_images=real,
                           difficulties=["clean", "occlusion", "crossed", "noise150"],
                           warmup=0, plots=False, loop_steps=8)
    ctx = Ctx(tmp_path)
    m = task.run(ctx)
    for name in ("som", "kmeans", "thinning"):
        assert np.isfinite(m[f"extract_ms_{name}"])
        assert m[f"centerline_error_px_{name}"] <= 1.5
        assert f"ordered_error_px_{name}_occlusion" in m
        assert m[f"failures_{name}_clean"] == 0 and m[f"wrong_{name}_clean"] == 0
        # a rod under another rod: bridged, within a few px
        assert m[f"ordered_error_worst_px_{name}_crossed"] <= 3.0
        assert m[f"failures_{name}_noise150"] == 2 and m[f"wrong_{name}_noise150"] == 0
        # in the loop: every part timed, the steps/s consistent with them, no bad frame
        parts = [m[f"loop_{k}_ms_{name}"] for k in ("step", "observe", "encode", "control")]
        assert all(x > 0 for x in parts) and m[f"loop_bad_frames_{name}"] == 0
        assert 0.3 < m[f"loop_steps_per_s_{name}"] * sum(parts) / 1e3 < 3.0
        # the render is timed again apart (not compared with the step's median: 8 steps on
        # a loaded machine can put one above the other)
        assert 0 < m[f"loop_render_ms_{name}"] < 1e3
        if real:
            assert 0.9 <= m[f"real_coverage_{name}"] <= 1.0
            assert 0.0 <= m[f"gaps_coverage_{name}"] <= 1.0
            assert m[f"gaps_gaps_bridged_{name}"] >= 1.0
            assert m[f"real_ref_ms_{name}"] > 0  # the machine's speed beside the masks
    assert m["extract_ms"] == m["extract_ms_som"]
    md = ctx.texts["bench_centerline.md"]
    assert "1.68 s" in md and "| som | clean |" in md
    assert "## In the loop (paper_sim, 8 steps" in md
    if real:
        assert "| mbest_s1 (one cable, self-crossing loops) | 0.997 (worst 0.92), 22 ms" in md
        assert "a fixed reference workload timed beside each mask" in md
    assert (tmp_path / "bench_centerline.json").exists()


def test_missing_real_data_is_skipped_with_a_note(tmp_path):
    task = registry.create("task", "bench_centerline", n_frames=1, difficulties=["clean"],
                           extractors=["thinning"], real_data_dir=str(tmp_path / "nope"),
                           warmup=0, plots=False, loop_steps=0)
    ctx = Ctx(tmp_path)
    m = task.run(ctx)
    assert "real_coverage_thinning" not in m and "loop_steps_per_s_thinning" not in m
    assert ctx.tags.get("rodexp.bench_centerline.real") == "missing"
    assert "not found" in ctx.texts["bench_centerline.md"]
