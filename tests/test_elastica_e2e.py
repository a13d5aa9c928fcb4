"""End-to-end: ``backend=elastica`` through the ``rodexp`` command, and the transfer preset
``+experiment=sim_to_elastica`` (small sizes; the full runs are in the backend's README)."""

import pytest
from test_cli_e2e import _run, _runs


@pytest.mark.slow
def test_switch_physics_and_transfer(outputs):
    """The same job on the sim and, with backend=elastica only, on the Cosserat rod (features
    fitted on each one's own shapes); then fitted on the sim and servoing on elastica: the
    sim fit is reused from the cache (same key), the targets are the same."""
    small = ["features=pca", "features.p=2", "task.fit.samples=120", "task.n_targets=2",
             "task.target_seed=3", "task.plots=false"]
    _run(small, outputs)
    _run([*small, "backend=elastica"], outputs)
    _run([*small, "backend=elastica", "task.fit.backend=sim"], outputs)
    client, runs = _runs(outputs, "deform")
    runs = sorted(runs, key=lambda r: r.info.start_time)
    assert [r.data.params["backend.name"] for r in runs] == ["sim", "elastica", "elastica"]
    sim, ela, xfer = (r.data for r in runs)
    for d in (sim, ela, xfer):
        assert d.metrics["n_targets"] == 2
        assert d.metrics["n_solver_error"] == 0 and d.metrics["n_infeasible"] == 0
    assert sim.tags["rodexp.features_source"] == "fitted"
    assert ela.tags["rodexp.features_source"] == "fitted"  # its own shapes: another key
    assert xfer.tags["rodexp.features_source"] == "cache"  # the sim run's fit
    assert xfer.metrics["success_rate"] >= 0.5
    # the preset composes and selects what it says
    proc = _run(["+experiment=sim_to_elastica", "--cfg", "job"], outputs)
    for line in ("name: elastica", "backend: sim", "name: inverse", "n_targets: 20"):
        assert line in proc.stdout, line
