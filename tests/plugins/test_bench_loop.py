"""Task ``bench_loop`` (cost per update / command, recovery) and the report's ranking verdict."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rodexp import registry
from rodexp.plugins.tasks.report import bootstrap_ci, ranking_verdict


class FakeCtx:
    """The part of the run context bench_loop uses."""

    def __init__(self, run_dir: Path, seed: int = 0):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.seed = seed
        self.files: dict[str, str] = {}

    def log_dict(self, obj, filename):
        self.files[filename] = json.dumps(obj)

    def log_text(self, text, filename):
        self.files[filename] = text


def test_bench_loop_logs_every_estimator_and_controller_per_shape(tmp_path):
    task = registry.create("task", "bench_loop", n_updates=20, n_commands=20, warmup=2,
                           recovery_draws=3, recovery_shapes=[[4, 2], [6, 6]],
                           variants={"sr1_tau0": {"name": "sr1", "tau": 0.0}})
    m = task.run(FakeCtx(tmp_path))
    ests = [n for n in registry.available("estimator") if n != "oracle"] + ["sr1_tau0"]
    for name in ests:
        for shape in ("4x2", "6x6", "4x6"):
            assert 0 < m[f"update_us_{name}_{shape}"] <= m[f"update_us_p90_{name}_{shape}"]
        assert m[f"recovery_pass_{name}_6x6"] in (0.0, 1 / 3, 2 / 3, 1.0)
    for name in registry.available("controller"):
        assert m[f"command_us_{name}_4x6"] > 0
    for name in ests:  # the control step: update + the MPC's command (with limits)
        for shape in ("4x2", "6x6", "4x6"):
            assert 0 < m[f"step_us_{name}_{shape}"] <= m[f"step_us_p90_{name}_{shape}"]
    assert m["step_us_max_median"] == max(v for k, v in m.items() if k.startswith(
        "step_us_") and "_p90_" not in k and k != "step_us_max_median")
    assert "update_us_oracle_4x2" not in m  # needs a backend: listed as not timed
    assert m["update_us_max_median"] == max(v for k, v in m.items() if k.startswith(
        "update_us_") and "_p90_" not in k and k != "update_us_max_median")
    assert m["recovery_worst_r1_6x6"] < 1e-2


def test_bench_loop_writes_its_tables(tmp_path):
    ctx = FakeCtx(tmp_path)
    registry.create("task", "bench_loop", estimators=["r1"], controllers=["mpc"], n_updates=10,
                    n_commands=10, warmup=0, recovery=False).run(ctx)
    detail = json.loads(ctx.files["bench_loop.json"])
    # the QP MPC keeps limits, so it is timed also with the dual-arm-like limits
    assert {r["label"] for r in detail["cost"]} == {"r1", "mpc", "mpc_limits"}
    assert {(r["label"], r["p"], r["q"]) for r in detail["control_step"]} == {
        ("r1", 4, 2), ("r1", 6, 6), ("r1", 4, 6)}
    assert detail["step_controller"] == "mpc"
    assert detail["skipped_estimators"] == [] and detail["recovery"] == []
    md = ctx.files["bench_loop.md"]
    assert "| r1 |" in md and "| mpc |" in md and "| mpc_limits |" in md
    assert "recovery" not in md and "control step (update + mpc command)" in md
    ctx = FakeCtx(tmp_path)
    m = registry.create("task", "bench_loop", estimators=["r1"], controllers=["mpc"],
                        n_updates=10, n_commands=10, warmup=0, recovery=False,
                        step_controller="").run(ctx)
    assert not any(k.startswith("step_us") for k in m)


def test_bench_loop_logs_how_often_the_warm_start_solves_the_qp(tmp_path):
    """A warm-started MPC variant reports the fraction of QP solves its guess made
    (quadprog skipped); the default MPC (quadprog alone) reports none."""
    m = registry.create("task", "bench_loop", estimators=["r1"], controllers=["mpc"],
                        n_updates=60, n_commands=60, warmup=0, recovery=False,
                        shapes=[[4, 2], [6, 6]],
                        variants={"mpc_warm": {"name": "mpc", "warm_start": True}}
                        ).run(FakeCtx(tmp_path))
    for shape in ("4x2", "6x6"):
        assert 0.0 < m[f"warm_accept_command_mpc_warm_limits_{shape}"] <= 1.0
        assert m[f"command_us_mpc_warm_limits_{shape}"] > 0
        assert f"warm_accept_command_mpc_limits_{shape}" not in m
        assert f"warm_accept_step_r1_{shape}" not in m  # the step's controller: the default
    m = registry.create("task", "bench_loop", estimators=["r1"], controllers=["pinv"],
                        n_updates=60, n_commands=20, warmup=0, recovery=False,
                        shapes=[[4, 2]], step_params={"warm_start": True}).run(FakeCtx(tmp_path))
    assert 0.0 < m["warm_accept_step_r1_4x2"] <= 1.0


def test_bench_loop_config_errors_name_the_problem():
    with pytest.raises(ValueError, match=r"shapes: every entry must be \[p, q\]"):
        registry.create("task", "bench_loop", shapes=[[4]])
    with pytest.raises(ValueError, match="variants.x: 'nope' is neither"):
        registry.create("task", "bench_loop", variants={"x": {"name": "nope"}})
    with pytest.raises(ValueError, match="unknown estimator 'bfsg' \\(did you mean 'bfgs'"):
        registry.create("task", "bench_loop", estimators=["bfsg"])
    with pytest.raises(ValueError, match="step_controller: unknown controller 'mcp'"):
        registry.create("task", "bench_loop", step_controller="mcp")


# ----------------------------------------------------------------------------- ranking


def test_bootstrap_ci_covers_the_mean_and_is_paired():
    rng = np.random.default_rng(0)
    x = rng.normal(10.0, 2.0, size=200)
    est, lo, hi = bootstrap_ci(lambda a: a.mean(axis=-1), x, n_boot=2000)
    assert est == pytest.approx(x.mean())
    assert lo < 10.0 < hi and hi - lo == pytest.approx(2 * 1.96 * 2.0 / np.sqrt(200), rel=0.2)
    # paired: a constant offset between two columns has a zero-width interval
    pair = np.stack([x, x + 3.0], axis=1)
    d = bootstrap_ci(lambda a: (a[..., 1] - a[..., 0]).mean(axis=-1), pair, n_boot=500)
    assert d == pytest.approx((3.0, 3.0, 3.0))
    assert all(np.isnan(bootstrap_ci(lambda a: a.mean(axis=-1), np.array([]))))


def test_ranking_verdict_finds_the_paper_order_and_its_absence():
    rng = np.random.default_rng(1)
    n = 100
    base = rng.integers(10, 30, size=n).astype(float)
    conv = {k: np.ones(n) for k in ("r1", "sr1", "dfp", "bfgs")}
    paper = {"r1": base + 36, "sr1": base + 26, "dfp": base + 10, "bfgs": base}
    v = ranking_verdict(paper, conv, max_steps=300)
    assert v["holds"] and [p["order"] for p in v["pairs"]] == ["<", "<", "<"]
    assert [p["d_mean_common"][0] for p in v["pairs"]] == pytest.approx([-10, -16, -10])
    assert [p["paper"] for p in v["pairs"]] == [-10, -16, -10]
    same = {k: base + rng.normal(0, 1, size=n) for k in conv}
    v = ranking_verdict(same, conv, max_steps=300)
    assert not v["holds"] and all(p["order"] == "=" for p in v["pairs"])
    # a target that did not converge counts as max_steps in the median, and leaves the
    # common set
    c2 = {k: c.copy() for k, c in conv.items()}
    c2["bfgs"][: n // 2 + 1] = 0.0
    v = ranking_verdict(paper, c2, max_steps=300)
    assert v["per_estimator"]["bfgs"]["median_steps"][0] == 300.0
    assert v["n_common"] == n - (n // 2 + 1)
    assert v["per_estimator"]["bfgs"]["success"][0] == pytest.approx(0.49)
