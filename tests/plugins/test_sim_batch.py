"""The batched rod solver (``RodModel.solve_batch``) and the batched ``generate`` walks: the
same equilibria as the scalar solver for the same motions, stable only, snap-throughs through
the scalar fallback, and each walk the single-walk dataset of its own seed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rodexp import registry
from rodexp.data import load_dataset
from rodexp.interfaces import InfeasibleCommandError
from rodexp.plugins.backends.sim import SimBackend
from rodexp.plugins.backends.sim.rod import RodSolution
from rodexp.plugins.tasks.generate import generate_shapes, generate_shapes_batched

THETA_TOL = 1e-8  # rad: two Newton solves to tolerance 1e-9 from the same warm start
POINT_TOL = 1e-8  # m


def _target_paths(backend: SimBackend, B: int, steps: int, seed: int) -> np.ndarray:
    """(steps, B, 2, 3) end poses: B random-target motions in increments of 1 cm / 0.05 rad."""
    rng = np.random.default_rng(seed)
    lim = np.where(backend.dof_is_angular, 0.05, 0.01)
    r = np.tile(backend.r, (B, 1))
    targets = np.array([backend.sample_r(rng) for _ in range(B)])
    out = np.empty((steps, B, 2, 3))
    for k in range(steps):
        n = np.maximum(1, np.ceil(np.max(np.abs(targets - r) / lim, axis=1)))
        r = r + (targets - r) / n[:, None]
        for i in np.flatnonzero(n == 1):
            targets[i] = backend.sample_r(rng)
        out[k] = [backend.ends_from_r(ri) for ri in r]
    return out


@pytest.mark.parametrize("layout", ["paper_sim", "dual_arm"])
def test_solve_batch_is_the_scalar_solve_for_every_shape(layout):
    b = SimBackend(layout=layout)
    b.reset()
    rod = b.rod_
    B, steps = 16, 120
    paths = _target_paths(b, B, steps, seed=3)
    theta = np.tile(b.sol_.theta, (B, 1))
    mu = np.tile(b.sol_.mu, (B, 1))
    n_fallback = n_snap = 0
    for k in range(steps):
        sol = rod.solve_batch(paths[k], theta, mu, 0.99)
        for i in range(B):
            e = paths[k, i]
            ref = rod.solve(((*e[0],), (*e[1],)), theta[i], mu[i], 0.99)
            assert np.abs(sol.theta[i] - ref.theta).max() < THETA_TOL, (k, i, ref.method)
            np.testing.assert_allclose(sol.points[i], ref.points, atol=POINT_TOL, rtol=0)
            assert sol.energy_J[i] == pytest.approx(ref.energy_J, rel=1e-9, abs=1e-12)
            assert sol.method[i] == ref.method
            assert sol.fallback[i] == (ref.method != "newton")
            if sol.fallback[i]:
                assert sol.jump_rad[i] == ref.info["jump_rad"]
                n_snap += ref.info["jump_rad"] > 0.2
        n_fallback += int(sol.fallback.sum())
        theta, mu = sol.theta, sol.mu
    # the motions cross folds: the scalar fallback (downhill, snap-through) was exercised
    assert n_fallback >= 3 and n_snap >= 1, (n_fallback, n_snap)
    # every returned shape is a stable equilibrium (reduced Hessian positive definite)
    for i in range(0, B, 5):
        assert rod.kkt_inertia_ok(theta[i], mu[i], paths[-1, i, 0, 2], paths[-1, i, 1, 2])
        assert rod.reduced_hessian_eigs(theta[i], mu[i]).min() > 0


def test_solve_batch_checks_its_input():
    b = SimBackend()
    b.reset()
    rod = b.rod_
    E = np.tile(b.ends_, (3, 1, 1))
    T = np.tile(b.sol_.theta, (3, 1))
    with pytest.raises(ValueError, match=r"ends must have shape \(B, 2, 3\)"):
        rod.solve_batch(E[:, :, :2], T)
    with pytest.raises(ValueError, match="theta_init must have shape"):
        rod.solve_batch(E, T[:2])
    with pytest.raises(ValueError, match="mu_init must have shape"):
        rod.solve_batch(E, T, np.zeros((3, 3)))
    far = E.copy()
    far[1, 1, :2] = [0.9, 0.0]  # 0.9 m apart on a 0.8 m rod
    with pytest.raises(InfeasibleCommandError, match="shape 1 of 3: rod ends 0.9 m apart"):
        rod.solve_batch(far, T, max_ratio=0.99)


@pytest.mark.parametrize("mode,layout", [("targets", "paper_sim"), ("walk", "dual_arm")])
def test_batched_walks_are_the_single_walks_of_their_seeds(mode, layout):
    seed, walks, n = 11, 3, 181
    C, R, E, stats, TH, MU = generate_shapes_batched(
        SimBackend(layout=layout), n, seed, walks, mode, return_state=True)
    assert stats["walk_lengths"] == [61, 60, 60]
    assert C.shape == (n, 100, 2) and R.shape[0] == n and E.shape == (n, 2, 3)
    spawn = np.random.SeedSequence(seed).spawn(walks)
    start = 0
    for b, length in enumerate(stats["walk_lengths"]):
        sl = slice(start, start + length)
        Cs, Rs, Es, _ = generate_shapes(SimBackend(layout=layout), length,
                                        np.random.default_rng(spawn[b]), mode)
        # the same motion: targets or increments, sub-steps, recorded poses
        np.testing.assert_allclose(R[sl], Rs, atol=1e-12, rtol=0)
        np.testing.assert_allclose(E[sl], Es, atol=1e-12, rtol=0)
        np.testing.assert_allclose(C[sl][:, -1], E[sl][:, 1, :2], atol=1e-8)
        # the same equilibria: the scalar backend, put in the state of shape k - 1 and moved
        # to pose k, lands on shape k (sub-steps, fallback and all)
        replay = SimBackend(layout=layout)
        obs = replay.reset()
        np.testing.assert_allclose(C[start], replay.apply(R[start] - obs.r).centerline,
                                   atol=POINT_TOL, rtol=0)
        for k in range(start + 1, start + length):
            replay.ends_ = E[k - 1].copy()
            replay.sol_ = RodSolution(TH[k - 1], MU[k - 1], C[k - 1], 0.0, True, 0, "newton")
            got = replay.apply(R[k] - R[k - 1]).centerline
            np.testing.assert_allclose(C[k], got, atol=POINT_TOL, rtol=0, err_msg=f"k={k}")
        start += length


class _Ctx:
    """The part of the run context ``generate`` uses."""

    def __init__(self, run_dir: Path, seed: int = 0):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.seed = seed
        self.cfg = {"backend": {"name": "sim"}}
        self.artifacts: list = []

    def create(self, kind):
        assert kind == "backend"
        return registry.create("backend", "sim")

    def log_artifact(self, local_path, artifact_path=None):
        self.artifacts.append(str(local_path))


def test_generate_task_batched_dataset_and_the_single_walk(tmp_path):
    out = registry.create("task", "generate", n_samples=150, walks=4, progress=False).run(
        _Ctx(tmp_path / "a", seed=2))
    assert out["walks"] == 4 and out["fallbacks"] >= 0
    C, R, meta = load_dataset(tmp_path / "a" / "dataset.npz")
    assert meta["walk_lengths"] == [38, 38, 37, 37]
    assert meta["task_config"]["walks"] == 4 and "4 independent motions" in meta["motion"]
    # consecutive shapes are close within each walk; each walk starts at the start pose
    b = SimBackend()
    r0 = b.reset().r
    starts = np.cumsum([0, *meta["walk_lengths"][:-1]])
    for s, length in zip(starts, meta["walk_lengths"], strict=True):
        assert np.all(np.abs(np.diff(R[s:s + length], axis=0)) <= 0.01 + 1e-9)
        assert np.all(np.abs(R[s] - r0) <= 0.01 + 1e-9)
    # reproducible, checksummed
    registry.create("task", "generate", n_samples=150, walks=4, progress=False).run(
        _Ctx(tmp_path / "b", seed=2))
    assert load_dataset(tmp_path / "b" / "dataset.npz")[2]["sha256"] == meta["sha256"]
    # walks=1: the single walk of the run's seed, solved one shape at a time (as before)
    registry.create("task", "generate", n_samples=150, walks=1, progress=False).run(
        _Ctx(tmp_path / "c", seed=2))
    C1, R1, meta1 = load_dataset(tmp_path / "c" / "dataset.npz")
    Cs, Rs, _, _ = generate_shapes(SimBackend(), 150, np.random.default_rng(2))
    np.testing.assert_array_equal(C1, Cs)
    np.testing.assert_array_equal(R1, Rs)
    assert meta1["walk_lengths"] == [150] and "one motion" in meta1["motion"]
    json.loads((tmp_path / "c" / "dataset.json").read_text())  # valid metadata
    with pytest.raises(ValueError, match="walks must be >= 1"):
        registry.create("task", "generate", walks=0)


def test_descent_takes_a_newton_step_along_a_nearly_neutral_mode():
    """These ends (met by a generate walk) have a minimum whose reduced Hessian has an
    eigenvalue of about 1e-6: the Newton step there is long but lowers the energy by less
    than round-off, so the merit function cannot accept it, and the downhill solver used to
    stop with "line search failed" from every start. It now takes that step when it lowers
    the KKT residual, and finds the stable equilibrium."""
    from rodexp.plugins.backends.sim.rod import RodModel

    rod = RodModel(0.8, 100)
    ends = ((0.0, 0.0, 0.0), (0.13145343346990548, 0.4723780573312611, 0.0))
    sol = rod.solve(ends)
    eig = rod.reduced_hessian_eigs(sol.theta, sol.mu)
    assert 0 < eig.min() < 1e-4  # stable, with a nearly neutral mode
    a0, a1, dx, dy = rod._bc(ends)
    c, s, cx, cy = rod._residual(sol.theta, a0, a1, dx, dy)
    assert rod._kkt_res(rod._grad(sol.theta, c, a0, a1), s, c, sol.mu) < 1e-9
    assert max(abs(cx), abs(cy)) < 1e-12
    np.testing.assert_allclose(sol.points[-1], ends[1][:2], atol=1e-12)
