"""Cross-validation of the two rod physics on closed-form static shapes (xval.py, analytic.py):
clamped buckling at several end distances and pure-moment arcs, and what stretch changes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rodexp.plugins.backends.elastica.analytic import (
    buckling_parameter,
    circular_arc,
    clamped_buckling,
)
from rodexp.plugins.backends.elastica.xval import CASES, Case, run_case, stretch_rows


def test_closed_forms():
    """The buckling mode meets its clamps, has length L and the paper's midpoint deflection
    0.3143 L at d = 0.7 L; the arc has the right end pose."""
    for d in (0.5, 0.7, 0.9):
        c = clamped_buckling(d, 1.0, 2001)
        np.testing.assert_allclose(c[0], [0, 0], atol=1e-12)
        np.testing.assert_allclose(c[-1], [d, 0], atol=1e-9)
        assert np.linalg.norm(np.diff(c, axis=0), axis=1).sum() == pytest.approx(1.0, abs=1e-5)
        t = np.diff(c[:3], axis=0)[0]
        assert abs(math.atan2(t[1], t[0])) < 5e-3  # clamped along +x (first chord)
    assert clamped_buckling(0.7, 1.0, 1001)[500, 1] == pytest.approx(0.3143, abs=5e-5)
    assert 0 < buckling_parameter(0.9) < buckling_parameter(0.5) < 1
    a = circular_arc(math.pi, 1.0, 5)
    np.testing.assert_allclose(a[-1], [0.0, 2 / math.pi], atol=1e-12)
    with pytest.raises(ValueError, match="end distance ratio"):
        buckling_parameter(1.2)


def test_buckling_at_07_both_physics_within_1_percent():
    """The analytic first buckling mode of the clamped elastica (elliptic integrals): midpoint
    deflection 0.3143 L at end distance 0.7 L, both end angles 0. Elastica in the
    inextensible setting (stretch_ratio 1e6, 50 elements) and the sim (100 points) agree with
    the closed form to well within 1 % of L (measured: 2.4e-4 L and 6e-5 L)."""
    case = Case("buckling", 0.7)
    e = run_case(case, "elastica", stretch_ratio=1e6, n_elements=50)
    s = run_case(case, "sim")
    assert e["max_err_rel"] < 0.002 and s["max_err_rel"] < 0.001
    assert e["midpoint_rel"] == pytest.approx(0.3143, abs=0.001)
    assert s["midpoint_rel"] == pytest.approx(0.3143, abs=0.0005)
    assert e["max_stretch"] < 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES, ids=lambda c: c.label)
def test_all_closed_form_cases_within_1_percent(case):
    """Every case: within 1 % of L for the inextensible elastica (measured <= 3.5e-4 L) and
    the sim (<= 9e-5 L), and the default elastica (stretch_ratio 1e4: <= 3.7e-3 L)."""
    e = run_case(case, "elastica", stretch_ratio=1e6, n_elements=50)
    s = run_case(case, "sim")
    d = run_case(case, "elastica", n_elements=50)
    assert e["max_err_rel"] < 0.002, e
    assert s["max_err_rel"] < 0.001, s
    assert d["max_err_rel"] < 0.01, d


def test_a_diverging_rod_raises_and_is_reported():
    """A rod very soft in stretch and shear (stretch_ratio 1e3, GA = 0.32 EA) loses stability
    at 50 elements in the buckled case: a SolverError naming the parameters, and a row marked
    diverged in the stretch table (not a silent nonsense shape)."""
    from rodexp import registry
    from rodexp.interfaces import SolverError
    from rodexp.plugins.backends.elastica.xval import case_backend_params

    kw = case_backend_params(Case("buckling", 0.7))
    with pytest.raises(SolverError, match="diverged.*stretch_ratio 1000"):
        registry.create("backend", "elastica", **kw, stretch_ratio=1e3, n_elements=50).reset()
    (row,) = stretch_rows(Case("buckling", 0.7), (1e3,), (27 / 84,), n_elements=50)
    assert row["diverged"] and math.isnan(row["dev_rel"])


@pytest.mark.slow
def test_stretch_moves_the_shape_in_proportion():
    """Stretch makes the difference: against the sim, the buckled shape moves by about
    40 / stretch_ratio of L (strain under the buckling load), so ten times softer in stretch
    moves it about ten times more (more: nonlinear); shear ten times softer (GA = EA / 30)
    shears ten times more and moves the shape a little."""
    rows = stretch_rows(Case("buckling", 0.7), (1e3, 1e4), (27 / 84, 27 / 840),
                        n_elements=24)
    dev = {(r["stretch_ratio"], r["shear_ratio"]): r for r in rows}
    a, b = dev[(1e3, 27 / 84)], dev[(1e4, 27 / 84)]
    assert 5 < a["dev_rel"] / b["dev_rel"] < 40  # measured 22 (24 elements)
    assert a["max_stretch"] == pytest.approx(10 * b["max_stretch"], rel=0.2)
    assert 0.01 < a["dev_rel"] < 0.1  # a rubbery rod: visibly off the inextensible shape
    soft = dev[(1e4, 27 / 840)]
    assert soft["max_shear"] > 5 * b["max_shear"]
    assert soft["dev_rel"] < 4 * b["dev_rel"]  # measured 2.4
