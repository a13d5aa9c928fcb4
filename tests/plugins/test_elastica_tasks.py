"""Fitting on another backend (``task.fit.backend``) and the ``bench_elastica`` task."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from rodexp import registry
from rodexp.plugins.tasks.common import FitSettings, _cache_key, fit_backend_node


def _cfg(backend: dict) -> OmegaConf:
    return OmegaConf.create({"backend": backend, "features": {"name": "pca", "p": 4}})


def test_fit_on_the_sim_shares_the_sim_runs_cache_entry():
    """``backend=elastica task.fit.backend=sim`` fits on the sim with the run's geometry:
    the same cache key (so the same shapes and features) as the sim-on-sim run."""
    from rodexp.cli import _register_plugin_configs  # noqa: F401 - the registry is ready

    sim_node = {"name": "sim", "layout": "paper_sim", "length_m": 0.8, "gravity_mps2": 0.0}
    ela_node = {**sim_node, "name": "elastica", "stretch_ratio": 1e4, "settle_tol_m": 1e-5}
    fit = FitSettings(backend="sim")
    node = fit_backend_node(_cfg(ela_node), fit)
    assert node == sim_node
    assert _cache_key(_cfg(ela_node), fit) == _cache_key(_cfg(sim_node), FitSettings())
    # without fit.backend, or naming the run's own backend, nothing changes
    assert fit_backend_node(_cfg(ela_node), FitSettings()) == ela_node
    assert fit_backend_node(_cfg(ela_node), FitSettings(backend="elastica")) == ela_node
    assert _cache_key(_cfg(ela_node), FitSettings()) != _cache_key(_cfg(sim_node), FitSettings())
    # the fitting backend is built from that node
    b = registry.create_from_config("backend", node)
    assert type(b).__name__ == "SimBackend"
    with pytest.raises(registry.RegistryError, match="sim"):
        fit_backend_node(_cfg(ela_node), FitSettings(backend="simm"))


class FakeCtx:
    def __init__(self, run_dir: Path, **backend):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.seed = 0
        self.backend = backend
        self.metrics: dict = {}

    def create(self, kind):
        assert kind == "backend"
        return registry.create("backend", "elastica", **self.backend)

    def log_metric(self, key, value, step=None):
        self.metrics.setdefault(key, []).append((step, value))

    def log_dict(self, obj, filename):
        (self.run_dir / filename).write_text(json.dumps(obj, default=str))

    def log_text(self, text, filename):
        (self.run_dir / filename).write_text(text)


def test_bench_elastica_logs_cost_and_time_step(tmp_path):
    task = registry.create("task", "bench_elastica", n_steps=4, n_elements=[8, 16],
                           settle_tols_m=[1e-4, 1e-7], warmup_steps=1, stability_steps=400,
                           xval=False)
    ctx = FakeCtx(tmp_path / "run", n_elements=12)
    out = task.run(ctx)
    for k in ("step_ms_N8", "step_ms_N16", "time_steps_tol0", "time_steps_tol1", "step_ms",
              "us_per_time_step", "critical_dt_s", "dt_margin", "scaling_exponent_n"):
        assert np.isfinite(out[k]), k
    # finer rods need shorter steps and more of them; a tighter tolerance more settling
    assert out["dt_s_N16"] < 0.75 * out["dt_s_N8"]
    assert out["time_steps_N16"] > out["time_steps_N8"]
    assert out["time_steps_tol1"] > out["time_steps_tol0"]
    # the time step in use is stable, with a margin: the bound is conservative
    assert out["dt_margin"] >= 1.0
    assert out["critical_dt_s"] < 8.0 * out["dt_s"]
    assert "| 16 |" in (tmp_path / "run" / "cost.md").read_text()
    assert [s for s, _ in ctx.metrics["step_ms_by_n"]] == [8, 16]
