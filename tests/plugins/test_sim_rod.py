"""Physics of the discrete clamped-clamped elastica (rodexp.plugins.backends.sim.rod).

Analytic reference: the first (symmetric) buckling mode of a clamped-clamped inextensible
elastica with both end angles 0 and end distance D. It is made of four quarter-waves of the
inflectional elastica theta'' + lambda^2 sin(theta) = 0, each of length l = L / 4 = K(k) /
lambda, from a clamped end (theta = 0, maximal curvature) to an inflection point
(theta = alpha, k = sin(alpha / 2)). Over one quarter-wave the chord advances
l (2 E(k) / K(k) - 1) and rises 2 k / lambda = 2 k l / K(k). Hence

    D / L = 2 E(k) / K(k) - 1,      midpoint deflection / L = 2 * 2 k l / K / L = k / K(k),

with K, E the complete elliptic integrals of modulus k (scipy parameter m = k^2), and the
axial end force P = lambda^2 EI = 16 K(k)^2 EI / L^2. For D = 0.7 L: deflection 0.3143 L.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.special import ellipe, ellipk

from rodexp.interfaces import InfeasibleCommandError
from rodexp.plugins.backends.sim.rod import RodModel, check_reachable, stiffness_profile


def analytic_buckling(ratio: float) -> tuple[float, float]:
    """(midpoint deflection / L, P L^2 / EI) of the first clamped-clamped mode, D = ratio L."""
    m = brentq(lambda m: 2 * ellipe(m) / ellipk(m) - 1 - ratio, 1e-14, 1 - 1e-14)
    K = ellipk(m)
    return float(np.sqrt(m) / K), float(16 * K**2)


@pytest.fixture(scope="module")
def rod() -> RodModel:
    return RodModel(1.0, 100)


def test_analytic_formula_matches_the_paper_notes():
    assert analytic_buckling(0.7)[0] == pytest.approx(0.3143, abs=5e-5)


@pytest.mark.parametrize("ratio", [0.3, 0.5, 0.7, 0.9, 0.97])
def test_first_buckling_mode_matches_elliptic_integrals(rod, ratio):
    sol = rod.solve(((0.0, 0.0, 0.0), (ratio, 0.0, 0.0)))
    assert sol.stable
    defl = float(np.max(np.abs(sol.points[:, 1])))
    expected, _ = analytic_buckling(ratio)
    assert abs(defl - expected) < 0.005  # 0.5 % of L
    assert abs(defl - expected) < 2e-4  # in fact much closer (second-order scheme)
    np.testing.assert_allclose(sol.points[-1], [ratio, 0.0], atol=1e-9)


def test_buckling_end_force_matches_elliptic_integrals(rod):
    sol = rod.solve(((0.0, 0.0, 0.0), (0.7, 0.0, 0.0)))
    _, p = analytic_buckling(0.7)
    # mu is the force the rod exerts on end 1 in units of EI / L^2 (pushes outwards)
    assert sol.mu[0] == pytest.approx(p, rel=0.01)
    assert abs(sol.mu[1]) < 1e-6 * p


def test_discretisation_error_is_second_order():
    expected, _ = analytic_buckling(0.7)
    errs = []
    for n_points in (25, 49, 97):  # h halves each time; the midpoint is a node
        r = RodModel(1.0, n_points)
        sol = r.solve(((0.0, 0.0, 0.0), (0.7, 0.0, 0.0)))
        errs.append(abs(abs(sol.points[(n_points - 1) // 2, 1]) - expected))
    assert errs[1] < errs[0] / 3.5 and errs[2] < errs[1] / 3.5


@pytest.mark.parametrize("phi", [0.5, 1.5, 3.0])
@pytest.mark.parametrize("a0", [0.0, 0.7])
def test_pure_end_rotation_gives_a_circular_arc(rod, phi, a0):
    L = rod.length_m
    R = L / phi
    s = np.linspace(0.0, L, rod.n_points)
    local = np.stack([R * np.sin(s / R), R * (1 - np.cos(s / R))], axis=1)
    rot = np.array([[np.cos(a0), -np.sin(a0)], [np.sin(a0), np.cos(a0)]])
    arc = local @ rot.T + [0.2, -0.1]
    ends = ((0.2, -0.1, a0), (arc[-1, 0], arc[-1, 1], a0 + phi))
    sol = rod.solve(ends)
    assert sol.stable
    err = np.max(np.linalg.norm(sol.points - arc, axis=1))
    assert err < 0.005 * L
    assert err < 1e-4 * L  # in fact much closer (the polygon's chords differ by O(h^2))
    assert np.max(np.abs(sol.mu)) < 0.01 * phi  # (almost) no end force (units EI / L^2)


@pytest.mark.parametrize("a", [0.0, 0.4, -0.8])
def test_symmetric_boundary_conditions_give_symmetric_shapes(rod, a):
    d = 0.6
    sol = rod.solve(((0.0, 0.0, a), (d, 0.0, -a)))
    p = sol.points
    mirrored = np.stack([d - p[::-1, 0], p[::-1, 1]], axis=1)
    np.testing.assert_allclose(p, mirrored, atol=1e-7)


def _perturbations(rng, n, k=20):
    s = (np.arange(n) + 0.5) / n
    for _ in range(k):
        coef = rng.normal(size=6) / np.arange(1, 7)
        yield sum(c * np.sin((i + 1) * np.pi * s) for i, c in enumerate(coef)) + 0.2 * rng.normal(
            size=n
        ) / np.sqrt(n)


@pytest.mark.parametrize(
    "ends",
    [
        ((0.0, 0.0, 0.0), (0.7, 0.0, 0.0)),
        ((0.0, 0.0, 0.3), (0.4, 0.5, -1.0)),
        ((0.0, 0.0, 0.0), (0.2, 0.1, 2.5)),
    ],
)
def test_equilibrium_energy_not_above_admissible_neighbours(rod, ends):
    sol = rod.solve(ends)
    (x0, y0, a0), (x1, y1, a1) = ends
    dx, dy = x1 - x0, y1 - y0
    e0 = rod.energy(sol.theta, a0, a1)
    rng = np.random.default_rng(0)
    for pert in _perturbations(rng, rod.n):
        for eps in (1e-1, 1e-2, 1e-3):
            th = rod._project(sol.theta + eps * pert, dx, dy, iters=6)
            c = np.array([rod.h * np.cos(th).sum() - dx, rod.h * np.sin(th).sum() - dy])
            assert np.max(np.abs(c)) < 1e-12  # admissible: the ends are where they must be
            assert rod.energy(th, a0, a1) >= e0 - 1e-12


def test_stability_check_detects_the_antisymmetric_branch(rod):
    s = (np.arange(rod.n) + 0.5) / rod.n
    guess = 0.8 * (np.cos(2 * np.pi * s) - np.cos(4 * np.pi * s))  # antisymmetric shape
    ends = ((0.0, 0.0, 0.0), (0.7, 0.0, 0.0))
    theta, mu, stable = rod.stationary_newton(ends, guess)
    assert not stable
    assert not rod.kkt_inertia_ok(theta, mu, 0.0, 0.0)
    eig = rod.reduced_hessian_eigs(theta, mu)
    assert eig[0] < 0 < eig[1]  # exactly one unstable direction
    pts = rod.points(theta, (0.0, 0.0))
    stable_defl, _ = analytic_buckling(0.7)
    assert np.max(np.abs(pts[:, 1])) == pytest.approx(stable_defl / 2, rel=0.1)
    assert abs(pts[:, 1].sum()) < 1e-6  # antisymmetric

    # solve() from the same start notices and goes downhill to the stable mode
    sol = rod.solve(ends, guess)
    assert sol.stable and sol.method == "descent"
    assert rod.kkt_inertia_ok(sol.theta, sol.mu, 0.0, 0.0)
    assert np.min(rod.reduced_hessian_eigs(sol.theta, sol.mu)) > 0
    assert np.max(np.abs(sol.points[:, 1])) == pytest.approx(stable_defl, abs=2e-4)
    assert sol.energy_J < rod.energy(theta, 0.0, 0.0) * rod.energy_scale_J


def test_warm_start_follows_the_same_solution(rod):
    ends = ((0.0, 0.0, 0.2), (0.5, 0.3, -0.4))
    cold = rod.solve(ends)
    ends2 = ((0.0, 0.0, 0.2), (0.503, 0.302, -0.4))
    warm = rod.solve(ends2, cold.theta, cold.mu)
    assert warm.method == "newton" and warm.iterations <= 5
    cold2 = rod.solve(ends2)
    np.testing.assert_allclose(warm.points, cold2.points, atol=1e-8)


def test_unreachable_ends_raise_with_distances():
    msg = r"rod ends 1\.2 m apart on a 1 m rod \(max allowed 0\.99 m\)"
    with pytest.raises(InfeasibleCommandError, match=msg):
        RodModel(1.0, 50).solve(((0.0, 0.0, 0.0), (1.2, 0.0, 0.0)), max_ratio=0.99)
    with pytest.raises(InfeasibleCommandError, match="apart"):
        check_reachable(((0, 0, 0), (0.0, 0.995, 0)), 1.0, 0.99)
    assert check_reachable(((0, 0, 0), (0.0, 0.98, 0)), 1.0, 0.99) == pytest.approx(0.98)


def test_shape_independent_of_stiffness_scale_without_gravity():
    ends = ((0.0, 0.0, 0.3), (0.45, 0.2, -0.6))
    a = RodModel(0.8, 60, stiffness=0.01).solve(ends)
    b = RodModel(0.8, 60, stiffness=50.0).solve(ends)
    np.testing.assert_allclose(a.points, b.points, atol=1e-9)
    assert b.energy_J == pytest.approx(5000 * a.energy_J, rel=1e-9)


def test_gravity_makes_a_soft_rod_sag_more():
    ends = ((0.0, 0.0, 0.0), (0.6, 0.0, 0.0))
    kw = dict(linear_density_kgpm=0.1, gravity_mps2=9.81)
    stiff = RodModel(0.8, 60, stiffness=10.0, **kw).solve(ends)
    soft = RodModel(0.8, 60, stiffness=0.005, **kw).solve(ends)
    assert soft.points[:, 1].mean() < stiff.points[:, 1].mean() - 0.004
    assert soft.stable and stiff.stable


def test_stiffness_profile_breaks_symmetry():
    ends = ((0.0, 0.0, 0.0), (0.6, 0.0, 0.0))
    ei = stiffness_profile("linear", 80, 0.2)
    assert ei.mean() == pytest.approx(1.0) and ei[0] > ei[-1]
    sol = RodModel(1.0, 80, stiffness=ei).solve(ends)
    k = int(np.argmax(np.abs(sol.points[:, 1])))
    assert k > 40  # the soft half bends more: the peak moves towards end 1
    with pytest.raises(ValueError, match="unknown stiffness profile"):
        stiffness_profile("wavy", 10)
