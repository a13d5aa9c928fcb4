"""Unit tests of the Jacobian estimators: update rules, paper-literal forms, RLS, J0, plugins."""


import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from rodexp import jacobian_init as init
from rodexp.plugins.estimators import updates
from rodexp.plugins.estimators.broyden import (
    BFGS,
    DFP,
    R1,
    SR1,
    BFGSPaper,
    DFPPaper,
    R1Paper,
    SR1Paper,
)
from rodexp.plugins.estimators.rls import RLS
from rodexp.plugins.estimators.updates import UpdateStatus

SHAPES = [(4, 2), (4, 6), (3, 3), (6, 6)]
SECANT_RULES = [updates.r1, updates.sr1, updates.dfp, updates.bfgs]
QN_RULES = [updates.sr1, updates.dfp, updates.bfgs]
TEXTBOOK = {
    updates.sr1: updates.textbook_sr1,
    updates.dfp: updates.textbook_dfp,
    updates.bfgs: updates.textbook_bfgs,
}
CLASSES = {
    "r1": R1,
    "sr1": SR1,
    "dfp": DFP,
    "bfgs": BFGS,
    "rls": RLS,
    "r1_paper": R1Paper,
    "sr1_paper": SR1Paper,
    "dfp_paper": DFPPaper,
    "bfgs_paper": BFGSPaper,
}


def secant_error(J, u, y):
    """|J u - y| relative to the size of the terms."""
    return np.linalg.norm(J @ u - y) / (np.linalg.norm(y) + np.linalg.norm(J) * np.linalg.norm(u))


def random_frame(rng, p, q):
    return updates.polar(rng.normal(size=(p, q)))[0]


def spd(rng, n):
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n)


# ----------------------------------------------------------------------------- secant


@pytest.mark.parametrize("rule", SECANT_RULES, ids=lambda f: f.__name__)
@pytest.mark.parametrize("p,q", SHAPES)
def test_secant_condition_holds_exactly(rule, p, q):
    rng = np.random.default_rng(10 * p + q)
    n_updated = 0
    for _ in range(200):
        J, u, y = rng.normal(size=(p, q)), rng.normal(size=q), rng.normal(size=p)
        frames = [None] if rule is updates.r1 else [None, random_frame(rng, p, q)]
        for Q in frames:
            kw = {} if Q is None else {"Q": Q}
            J_new, status = rule(J, u, y, full_output=True, **kw)
            if status is UpdateStatus.UPDATED:
                n_updated += 1
                assert secant_error(J_new, u, y) < 1e-10
            else:
                assert J_new is J
    assert n_updated > 190 * (1 if rule is updates.r1 else 2)


@pytest.mark.parametrize("rule", SECANT_RULES, ids=lambda f: f.__name__)
def test_step_factor_relaxes_secant_condition(rule):
    rng = np.random.default_rng(1)
    J, u, y = rng.normal(size=(4, 2)), rng.normal(size=2), rng.normal(size=4)
    J_new = rule(J, u, y, step=0.25)
    np.testing.assert_allclose(J_new @ u - y, 0.75 * (J @ u - y), atol=1e-12)
    with pytest.raises(ValueError, match="step"):
        rule(J, u, y, step=0.0)


@pytest.mark.parametrize("p,q", SHAPES)
def test_rls_residual_shrinks_by_the_documented_factor(p, q):
    """RLS is not exactly secant: y - J_new u = lambda / (lambda + u^T P u) (y - J u)."""
    rng = np.random.default_rng(3)
    J, u, y = rng.normal(size=(p, q)), rng.normal(size=q), rng.normal(size=p)
    A = rng.normal(size=(q, q))
    P = A @ A.T + np.eye(q)
    for lam in (1.0, 0.9):
        J_new, P_new = updates.rls(J, P, u, y, forgetting=lam, p_max=1e12)
        factor = lam / (lam + u @ P @ u)
        np.testing.assert_allclose(y - J_new @ u, factor * (y - J @ u), rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(P_new, P_new.T)
        assert np.all(np.linalg.eigvalsh(P_new) > 0)


def test_inputs_are_not_modified():
    rng = np.random.default_rng(4)
    J, u, y = rng.normal(size=(4, 2)), rng.normal(size=2), rng.normal(size=4)
    copies = J.copy(), u.copy(), y.copy()
    for rule in SECANT_RULES + [updates.r1_paper, updates.sr1_paper, updates.dfp_paper]:
        rule(J, u, y)
    for a, b in zip((J, u, y), copies, strict=True):
        np.testing.assert_array_equal(a, b)


# ----------------------------------------------------------------------------- p = q reduction


@pytest.mark.parametrize("rule", QN_RULES, ids=lambda f: f.__name__)
def test_reduces_to_textbook_on_symmetric_data(rule):
    """p = q, J symmetric positive definite, y = B u with B SPD: frame Q = I and the
    default polar frame (Q = polar(J) = I) both give the textbook formula."""
    rng = np.random.default_rng(5)
    for n in (2, 3, 6):
        for _ in range(20):
            J, B, u = spd(rng, n), spd(rng, n), rng.normal(size=n)
            y = B @ u
            expected = TEXTBOOK[rule](J, u, y)
            scale = np.linalg.norm(expected)
            for kw in ({"Q": np.eye(n)}, {}):
                np.testing.assert_allclose(rule(J, u, y, **kw), expected, atol=1e-10 * scale)


@pytest.mark.parametrize("rule", QN_RULES, ids=lambda f: f.__name__)
def test_reduces_to_textbook_for_symmetric_indefinite_J_with_identity_frame(rule):
    rng = np.random.default_rng(6)
    A = rng.normal(size=(3, 3))
    J, u = A + A.T, rng.normal(size=3)
    y = spd(rng, 3) @ u
    expected = TEXTBOOK[rule](J, u, y)
    np.testing.assert_allclose(
        rule(J, u, y, Q=np.eye(3)), expected, atol=1e-10 * np.linalg.norm(expected)
    )


def test_textbook_forms_keep_symmetric_B_symmetric_so_they_cannot_learn_nonsymmetric_maps():
    """Why the plugins learn a frame: textbook SR1/DFP/BFGS map symmetric B to symmetric B."""
    rng = np.random.default_rng(7)
    J_true = rng.normal(size=(3, 3))
    for textbook in TEXTBOOK.values():
        B_k = np.eye(3)
        for _ in range(30):
            u = rng.normal(size=3)
            B_k = textbook(B_k, u, J_true @ u)
            np.testing.assert_allclose(B_k, B_k.T, atol=1e-8 * np.linalg.norm(B_k))
        assert np.linalg.norm(B_k - J_true) > 0.1 * np.linalg.norm(J_true)


# ----------------------------------------------------------------------------- recovery


def run(estimator, J_true, J0, n_moves, rng):
    estimator.reset(J0)
    for _ in range(n_moves):
        x = rng.normal(size=J_true.shape[1])
        u = 1e-2 * x / np.linalg.norm(x)  # random direction, fixed 1 cm amplitude
        estimator.update(u, J_true @ u)
    return np.linalg.norm(estimator.J - J_true) / np.linalg.norm(J_true)


@pytest.mark.parametrize("name", ["r1", "sr1", "dfp", "bfgs", "rls"])
@pytest.mark.parametrize("p,q", SHAPES)
def test_recovers_a_constant_linear_map_in_60_moves(name, p, q):
    # (from J0 = 0 and random J0; the contract suite's rule starts from the true map plus
    # noise, 40 draws per shape)
    """Relative Frobenius error < 1e-2 after 60 random moves of 1 cm, from J0 = 0 and from
    random J0. For q = 6 even R1 only contracts the squared error by about (1 - 1/q) per
    random move, (5/6)^60 ~ 2e-5, so single trials can miss 1e-2 by chance (about 1 in 15
    for R1 itself): there the median of 5 trials must be < 1e-2 and every trial < 1e-1."""
    rng = np.random.default_rng(1000 + 10 * p + q)
    errs = []
    for trial in range(5):
        J_true = rng.normal(size=(p, q))
        J0 = np.zeros((p, q)) if trial % 2 == 0 else rng.normal(size=(p, q))
        est = CLASSES[name]()
        errs.append(run(est, J_true, J0, 60, rng))
        assert est.n_skipped == 0
    errs = np.array(errs)
    if q < 6:
        assert errs.max() < 1e-2, errs
    else:
        assert np.median(errs) < 1e-2 and errs.max() < 1e-1, errs


@pytest.mark.parametrize("cls", [SR1, DFP, BFGS])
def test_polar_frame_is_frozen_and_does_not_learn_a_rotated_map(cls):
    """frame='polar' keeps the frame of J0 (documented limitation), 'learned' does not."""
    rng = np.random.default_rng(8)
    J_true = rng.normal(size=(3, 3))
    errs = {
        f: run(cls(frame=f), J_true, np.eye(3), 60, np.random.default_rng(9))
        for f in ("polar", "learned")
    }
    assert errs["learned"] < 1e-2 < errs["polar"]


# ----------------------------------------------------------------------------- degenerate data

finite_or_extreme = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False, width=64),
    st.sampled_from([0.0, -0.0, 1e-300, -1e-300, 5e-324, 1e300, -1e300, 1e-12, 1.0]),
)


def vectors(n):
    return st.one_of(
        hnp.arrays(np.float64, n, elements=finite_or_extreme),
        st.sampled_from([0.0, 1e-300, 1e300, 1e-8]).map(lambda v: np.full(n, v)),
    )


ALL_RULES = SECANT_RULES + [
    updates.r1_paper,
    updates.sr1_paper,
    updates.dfp_paper,
    updates.bfgs_paper,
]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    J=hnp.arrays(np.float64, (4, 2), elements=st.floats(-1e6, 1e6, width=64)),
    u=vectors(2),
    y=vectors(4),
)
def test_no_nan_or_inf_for_any_data(J, u, y):
    for rule in ALL_RULES:
        J_new, status = rule(J, u, y, full_output=True)
        assert np.all(np.isfinite(J_new)), (rule.__name__, status)
        if status.skipped:
            assert J_new is J
    J_new, P_new = updates.rls(J, 1e6 * np.eye(2), u, y)
    assert np.all(np.isfinite(J_new)) and np.all(np.isfinite(P_new))
    for Q in (updates.polar(J)[0], np.zeros((4, 2))):
        for rule in QN_RULES:
            assert np.all(np.isfinite(rule(J, u, y, Q=Q)))


@pytest.mark.parametrize("rule", SECANT_RULES, ids=lambda f: f.__name__)
def test_skip_rules_return_J_unchanged_with_a_status(rule):
    J = np.arange(8.0).reshape(4, 2)
    for u, y, expected in [
        (np.zeros(2), np.ones(4), UpdateStatus.SMALL_U),
        (np.full(2, 1e-13), np.ones(4), UpdateStatus.SMALL_U),
        (np.ones(2), np.full(4, np.inf), UpdateStatus.NONFINITE),
        (np.full(2, 1e-12), np.full(4, 1e300), UpdateStatus.NONFINITE),
        (np.ones(2), J @ np.ones(2), UpdateStatus.EXACT),
    ]:
        J_new, status = rule(J, u, y, full_output=True)
        assert status is expected and J_new is J


def test_sr1_skips_when_the_residual_is_orthogonal_to_the_move():
    """Nocedal & Wright eq. 6.26 in the frame Q = I: r^T u = 0 -> skipped_degenerate."""
    J = np.eye(2)
    u = np.array([1.0, 0.0])
    y = J @ u + np.array([0.0, 1.0])
    J_new, status = updates.sr1(J, u, y, Q=np.eye(2), full_output=True)
    assert status is UpdateStatus.DEGENERATE and J_new is J


def test_huge_moves_do_not_overflow():
    rng = np.random.default_rng(11)
    J_true = rng.normal(size=(4, 2))
    u = np.array([3e305, -1e305])
    for rule in SECANT_RULES:
        J_new, status = rule(np.zeros((4, 2)), u, J_true @ u, full_output=True)
        assert status is UpdateStatus.UPDATED
        assert secant_error(J_new, u / 1e305, J_true @ u / 1e305) < 1e-12


def test_bfgs_and_sr1_start_as_r1_from_zero():
    rng = np.random.default_rng(12)
    u, y = rng.normal(size=6), rng.normal(size=4)
    expected = updates.r1(np.zeros((4, 6)), u, y)
    for rule in QN_RULES:
        np.testing.assert_allclose(rule(np.zeros((4, 6)), u, y), expected, atol=1e-14)


def test_shape_errors_name_the_expected_shape():
    J = np.zeros((4, 2))
    with pytest.raises(ValueError, match=r"u must have shape \(q,\) = \(2,\), got \(3,\)"):
        updates.r1(J, np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match=r"y must have shape \(p,\) = \(4,\), got \(2,\)"):
        updates.bfgs(J, np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match=r"Q must have shape"):
        updates.dfp(J, np.ones(2), np.ones(4), Q=np.eye(2))
    with pytest.raises(ValueError, match=r"P must have shape"):
        updates.rls(J, np.eye(3), np.ones(2), np.ones(4))


# ----------------------------------------------------------------------------- paper forms


def test_paper_sr1_and_bfgs_equal_r1():
    rng = np.random.default_rng(13)
    for p, q in SHAPES:
        for _ in range(50):
            J, u, y = rng.normal(size=(p, q)), rng.normal(size=q), rng.normal(size=p)
            ref = updates.r1(J, u, y)
            for rule in (updates.r1_paper, updates.sr1_paper, updates.bfgs_paper):
                got = rule(J, u, y)
                assert np.linalg.norm(got - ref) <= 1e-10 * np.linalg.norm(ref), rule.__name__


def test_paper_dfp_violates_the_secant_condition_and_matches_its_expansion():
    rng = np.random.default_rng(14)
    for p, q in SHAPES:
        J, u, y = rng.normal(size=(p, q)), rng.normal(size=q), rng.normal(size=p)
        got = updates.dfp_paper(J, u, y)
        assert secant_error(got, u, y) > 1e-2
        r, nu, ny = y - J @ u, np.linalg.norm(u), np.linalg.norm(y)
        expansion = (
            J
            + np.outer(r, u) / nu**2
            + (r @ y) * np.outer(y, u) / (nu * ny) ** 2
            - ny / nu * np.outer(r, u)
        )
        np.testing.assert_allclose(got, expansion, rtol=1e-10, atol=1e-12)


# ----------------------------------------------------------------------------- RLS


def test_rls_covariance_stays_bounded_without_excitation():
    """Wind-up: 500 moves along one axis with lambda = 0.9 would grow P by 0.9^-500."""
    est = RLS(forgetting=0.9, delta=1e4, p_max=1e8)
    est.reset(np.zeros((4, 2)))
    J_true = np.arange(8.0).reshape(4, 2)
    for _ in range(500):
        u = np.array([1e-2, 0.0])
        est.update(u, J_true @ u)
    w = np.linalg.eigvalsh(est.P_)
    assert np.all(np.isfinite(w)) and w.max() <= 1e8 * (1 + 1e-12) and w.min() >= 0.0
    np.testing.assert_allclose(est.J[:, 0], J_true[:, 0], rtol=1e-6)
    u = np.array([0.0, 1e-2])  # the unexcited direction is learned at once
    est.update(u, J_true @ u)
    np.testing.assert_allclose(est.J, J_true, rtol=1e-3)


def test_rls_skips_tiny_moves_without_forgetting():
    est = RLS()
    est.reset(np.ones((3, 3)))
    P0 = est.P_.copy()
    est.update(np.zeros(3), np.ones(3))
    assert est.n_skipped == 1 and est.last_status is UpdateStatus.SMALL_U
    np.testing.assert_array_equal(est.P_, P0)


# ----------------------------------------------------------------------------- J0


def test_exploratory_moves_are_small_paired_and_non_collinear():
    is_ang = [False, False, True, False, False, True]
    U = init.exploratory_moves(6, 20, 0.005, 0.05, is_ang, rng=0)
    assert U.shape == (20, 6)
    assert np.linalg.matrix_rank(U) == 6
    amp = np.where(is_ang, 0.05, 0.005)
    assert np.all(np.abs(U) <= amp + 1e-15)
    np.testing.assert_allclose(U[0::2] + U[1::2], 0.0)  # pairs return to the start
    np.testing.assert_allclose(U[:12:2], np.diag(amp))  # one axis at a time first
    unit = U / np.linalg.norm(U, axis=1, keepdims=True)
    cos = np.abs(unit[0::2] @ unit[0::2].T) - np.eye(10)
    assert cos.max() < 1 - 1e-6  # no two pairs share a direction


def test_exploratory_moves_with_n_moves_equal_q_and_errors():
    U = init.exploratory_moves(3, 3, 0.01, 0.1, rng=1)
    np.testing.assert_allclose(U, 0.01 * np.eye(3))
    with pytest.raises(ValueError, match="n_moves must be >= q = 3"):
        init.exploratory_moves(3, 2, 0.01, 0.1)
    with pytest.raises(ValueError, match="is_angular"):
        init.exploratory_moves(3, 3, 0.01, 0.1, is_angular=[True])
    with pytest.raises(ValueError, match="amplitude_linear"):
        init.exploratory_moves(3, 3, 0.0, 0.1)


@pytest.mark.parametrize("p,q", SHAPES)
def test_jacobian_from_q_moves_is_exact(p, q):
    rng = np.random.default_rng(15)
    J_true = rng.normal(size=(p, q))
    U = init.exploratory_moves(q, q, 0.01, 0.1, is_angular=[i % 3 == 2 for i in range(q)])
    J0 = init.jacobian_from_moves(U, U @ J_true.T)
    assert np.linalg.norm(J0 - J_true) <= 1e-10 * np.linalg.norm(J_true)
    U = init.exploratory_moves(q, 2 * q + 5, 0.01, 0.1, rng=2)
    J0 = init.jacobian_from_moves(U, U @ J_true.T)
    assert np.linalg.norm(J0 - J_true) <= 1e-10 * np.linalg.norm(J_true)


def test_jacobian_from_collinear_moves_is_a_clear_error():
    U = np.array([[1.0, 2.0], [2.0, 4.0], [-1.0, -2.0]])
    with pytest.raises(ValueError, match="span only 1 of q = 2"):
        init.jacobian_from_moves(U, np.zeros((3, 4)))
    with pytest.raises(ValueError, match="one row per move"):
        init.jacobian_from_moves(np.eye(2), np.zeros((3, 4)))


def test_simple_initialisers():
    np.testing.assert_array_equal(init.identity_jacobian(4, 2, 0.5), 0.5 * np.eye(4, 2))
    np.testing.assert_array_equal(init.zero_jacobian(3, 6), np.zeros((3, 6)))
    a, b = init.random_jacobian(4, 6, rng=3), init.random_jacobian(4, 6, rng=3)
    assert a.shape == (4, 6)
    np.testing.assert_array_equal(a, b)


# ----------------------------------------------------------------------------- plugins


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_config_file_matches_the_schema(name):
    """conf/estimator/<name>.yaml composes to the Config defaults (it restates none of them:
    it starts from the stored schema), and the plugin builds from the composed node."""
    import dataclasses

    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    from rodexp import cli

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=cli.conf_dir(), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"estimator={name}"])
    node = OmegaConf.to_container(cfg.estimator)
    assert node.pop("name") == name
    cls = CLASSES[name]
    defaults = {f.name: f.default for f in dataclasses.fields(cls.Config)}
    assert node == defaults
    est = cls(**node)
    assert dataclasses.asdict(est.cfg) == defaults


def test_plugin_bookkeeping_and_errors():
    est = SR1(step=1.0)
    with pytest.raises(RuntimeError, match="before reset"):
        est.update(np.ones(2), np.ones(4))
    with pytest.raises(RuntimeError, match="before reset"):
        _ = est.J
    est.reset(np.zeros((4, 2)))
    assert est.last_status is None
    est.update(np.zeros(2), np.ones(4))
    assert est.n_skipped == 1 and est.last_status is UpdateStatus.SMALL_U
    est.update(np.ones(2), np.ones(4))
    assert est.n_updates == 2 and est.n_skipped == 1
    assert est.last_status is UpdateStatus.UPDATED
    est.reset(np.zeros((4, 2)))
    assert est.n_updates == 0 and est.n_skipped == 0


def test_plugin_config_is_validated():
    with pytest.raises(ValueError, match="step"):
        R1(step=1.5)
    with pytest.raises(ValueError, match="frame"):
        BFGS(frame="bogus")
    with pytest.raises(ValueError, match="forgetting"):
        RLS(forgetting=0.0)
    with pytest.raises(ValueError, match="p_min <= delta <= p_max"):
        RLS(delta=1e10)
    with pytest.raises(ValueError, match="square"):
        DFP(frame="identity").reset(np.zeros((4, 2)))


def test_plugin_accepts_a_config_instance():
    est = BFGS(BFGS.Config(step=0.5, frame="identity"))
    est.reset(np.eye(3))
    u, y = np.array([1.0, 0.0, 0.0]), np.array([2.0, 1.0, 0.0])
    J = est.update(u, y)
    np.testing.assert_allclose(J @ u - y, 0.5 * (u - y), atol=1e-12)


# ----------------------------------------------------------------------------- safeguard


def _symmetric_recovery(textbook, n, n_draws=40, seed=0):
    """Textbook update of a symmetric B on an exactly symmetric SPD map S (the polar core
    of a random map), from an SPD start near it; relative errors after 60 moves of 1 cm."""
    errs = []
    for d in range(n_draws):
        rng = np.random.default_rng([seed, n, d])
        A = rng.normal(size=(n, n))
        S = updates.polar(A)[1]
        B = updates.polar(A + 0.3 * rng.normal(size=(n, n)))[1]
        for _ in range(60):
            x = rng.normal(size=n)
            u = 1e-2 * x / np.linalg.norm(x)
            if np.linalg.norm(S @ u - B @ u) > 1e-13 * np.linalg.norm(S @ u):
                B = textbook(B, u, S @ u)
        errs.append(np.linalg.norm(B - S) / np.linalg.norm(S))
    return np.array(errs)


def test_textbook_dfp_and_bfgs_miss_the_recovery_rule_even_on_symmetric_maps():
    """Why sr1/dfp/bfgs carry a safeguard (``tau``): on an exactly symmetric 6 x 6 SPD map,
    from an SPD start, textbook DFP and BFGS miss 1e-2 after 60 random moves in many draws
    (slow self-correction in their weighted norms when the map is ill-conditioned; Powell
    1986), where PSB, the least change in the Frobenius norm, and SR1 do not."""
    misses = {
        f.__name__: int(np.sum(_symmetric_recovery(f, 6) > 1e-2))
        for f in (updates.textbook_dfp, updates.textbook_bfgs, updates.textbook_psb,
                  updates.textbook_sr1)
    }
    assert misses["textbook_dfp"] >= 5 and misses["textbook_bfgs"] >= 3, misses
    assert misses["textbook_psb"] == 0 and misses["textbook_sr1"] == 0, misses


@pytest.mark.parametrize("cls", [SR1, DFP, BFGS])
def test_previous_design_tau0_is_kept_and_the_default_tau_recovers_better(cls):
    """``tau=0`` is the previous design (no safeguard); at 6 x 6 it misses the recovery rule
    for DFP and BFGS, the default tau does not (the contract suite holds the rule)."""
    from rodexp.plugins.estimators.benchmark import recovery_errors

    old = recovery_errors(lambda: cls(tau=0.0), 6, 6, n_draws=40, seed=0)
    new = recovery_errors(cls, 6, 6, n_draws=40, seed=0)
    assert np.sum(new <= 1e-2) >= 39
    assert np.max(new) < 1e-2 and np.sum(old <= 1e-2) <= np.sum(new <= 1e-2)
    if cls is not SR1:
        assert np.sum(old <= 1e-2) <= 34, np.sort(old)[-8:]


@pytest.mark.parametrize("rule", QN_RULES, ids=lambda f: f.__name__)
def test_safeguard_falls_back_to_textbook_psb_and_keeps_the_secant_condition(rule):
    """With Q = I and symmetric J, a step whose pair fails the method's cosine test at tau is
    exactly textbook PSB (status ``updated_psb``); one that passes is exactly the textbook
    method; the secant condition holds either way."""
    rng = np.random.default_rng(21)
    seen = set()
    for _ in range(300):
        n = int(rng.integers(2, 7))
        A = rng.normal(size=(n, n))
        J, u = A + A.T, rng.normal(size=n)
        y = rng.normal(size=n)
        J_new, status = rule(J, u, y, Q=np.eye(n), tau=0.5, full_output=True)
        if status.skipped:
            continue
        seen.add(status)
        ref = (updates.textbook_psb if status is UpdateStatus.FALLBACK else TEXTBOOK[rule])(
            J, u, y)
        np.testing.assert_allclose(J_new, ref, atol=1e-9 * np.linalg.norm(ref))
        assert secant_error(J_new, u, y) < 1e-10
    assert seen == {UpdateStatus.UPDATED, UpdateStatus.FALLBACK}


@pytest.mark.parametrize("rule", QN_RULES, ids=lambda f: f.__name__)
def test_plugin_default_tau_is_textbook_on_well_conditioned_symmetric_data(rule):
    """The plugins' default tau changes nothing where the pair is well conditioned: SPD J
    and B with condition numbers of a few, Q = I -> the textbook formula, never PSB."""
    cls = {updates.sr1: SR1, updates.dfp: DFP, updates.bfgs: BFGS}[rule]
    tau = cls.Config().tau
    rng = np.random.default_rng(22)
    n_textbook = 0
    for _ in range(200):
        n = int(rng.integers(2, 7))
        J, B, u = spd(rng, n), spd(rng, n), rng.normal(size=n)
        J_new, status = rule(J, u, B @ u, Q=np.eye(n), tau=tau, full_output=True)
        if status is UpdateStatus.UPDATED:
            n_textbook += 1
            ref = TEXTBOOK[rule](J, u, B @ u)
            np.testing.assert_allclose(J_new, ref, atol=1e-10 * np.linalg.norm(ref))
    assert n_textbook >= (150 if rule is updates.sr1 else 190)


def reference_learned_step(kind, J, A, u, y, eps, tau):
    """The documented learned-frame step written plainly (no fused products): companion R1,
    Q = polar(A_new), P_D = Q^T Q, the completed core, the cosine safeguard, and the core
    update taken from the textbook formulas: ``(J_new, A_new, status)``."""
    A_new = A + np.outer(y - A @ u, u) / (u @ u)
    Q = updates.polar(A_new)[0]
    p, q = J.shape
    uh, yh = u / np.linalg.norm(u), y / np.linalg.norm(u)
    P_D = Q.T @ Q
    C = Q.T @ J
    S = P_D @ (0.5 * (C + C.T)) @ P_D
    J_pre = J + Q @ (S - C)
    sv = np.linalg.svd(S, compute_uv=False)
    sv = sv[sv > q * np.finfo(float).eps * sv[0]]
    mu = float(np.exp(np.mean(np.log(sv))))
    S_c = S + mu * (np.eye(q) - P_D)
    c = Q.T @ yh + mu * (np.eye(q) - P_D) @ uh
    r = yh - J_pre @ uh
    rc, r_perp = Q.T @ r, r - Q @ (Q.T @ r)
    cos = {"sr1": abs(rc @ uh) / np.linalg.norm(rc), "dfp": c @ uh / np.linalg.norm(c)}
    cos["bfgs"] = min(cos["dfp"], uh @ S_c @ uh / np.linalg.norm(S_c @ uh))
    if cos[kind] < tau:
        kind, status = "psb", UpdateStatus.FALLBACK
    else:
        status = UpdateStatus.UPDATED
    textbook = {"sr1": updates.textbook_sr1, "dfp": updates.textbook_dfp,
                "bfgs": updates.textbook_bfgs, "psb": updates.textbook_psb}[kind]
    dS = textbook(S_c, uh, c) - S_c
    v = uh if kind in ("sr1", "psb") else c
    return J_pre + Q @ dS + np.outer(r_perp, v) / (v @ uh), A_new, status


STEP_SHAPES = [(4, 2), (3, 3), (4, 6), (6, 6), (2, 5), (5, 1), (6, 4)]


def _steps_against_the_formulas(cls, p, q):
    """Walk 25 8-step trajectories, checking each step against the plain formulas; return
    the statuses seen."""
    c = cls().cfg
    seen = set()
    for d in range(25):
        rng = np.random.default_rng([p, q, d])
        J_true = rng.normal(size=(p, q))
        est = cls()
        est.reset(J_true + 0.3 * rng.normal(size=(p, q)))
        J, A = est.J, est.A_.copy()
        for _ in range(8):
            x = rng.normal(size=q)
            u = 1e-2 * x / np.linalg.norm(x)
            y = J_true @ u + 1e-4 * rng.normal(size=p)
            J_ref, A_ref, status = reference_learned_step(cls._kind, J, A, u, y, c.eps, c.tau)
            J_new = est.update(u, y)
            assert est.last_status is status
            seen.add(status)
            np.testing.assert_allclose(J_new, J_ref, rtol=0, atol=1e-11 * np.abs(J_ref).max())
            np.testing.assert_allclose(est.A_, A_ref, rtol=0, atol=1e-12 * np.abs(A_ref).max())
            J, A = J_new, est.A_.copy()
    return seen


@pytest.mark.parametrize("cls", [SR1, DFP, BFGS])
@pytest.mark.parametrize("p,q", STEP_SHAPES)
def test_plugin_step_equals_the_documented_formulas(cls, p, q):
    """The plugins' fused step (``updates.quasi_newton_step``: companion R1, polar frame,
    symmetric core) equals the formulas written plainly, status included, along 8-step
    trajectories."""
    assert UpdateStatus.UPDATED in _steps_against_the_formulas(cls, p, q)


@pytest.mark.parametrize("cls", [SR1, DFP, BFGS])
def test_the_default_tau_gives_textbook_and_psb_steps(cls):
    """Over the shapes above, the default safeguard takes both branches, and both equal the
    plain formulas."""
    seen = set().union(*(_steps_against_the_formulas(cls, p, q) for p, q in STEP_SHAPES))
    assert {UpdateStatus.UPDATED, UpdateStatus.FALLBACK} <= seen, seen


def test_plugins_give_the_documented_status_on_unusual_data():
    """Tiny, zero, exact or non-finite data: J (and the companion) unchanged, with the
    documented status; the next ordinary step updates."""
    J = np.arange(8.0).reshape(4, 2) / 8.0
    for cls in (R1, SR1, DFP, BFGS):
        for u, y, status in [(np.zeros(2), np.ones(4), UpdateStatus.SMALL_U),
                             (np.full(2, 1e-300), np.ones(4), UpdateStatus.SMALL_U),
                             (np.zeros(2), np.full(4, np.inf), UpdateStatus.NONFINITE),
                             (np.ones(2), np.full(4, np.inf), UpdateStatus.NONFINITE),
                             (np.ones(2), J @ np.ones(2), UpdateStatus.EXACT)]:
            est = cls()
            est.reset(J)
            est.update(u, y)
            assert est.last_status is status, (cls.__name__, u, y)
            np.testing.assert_allclose(est.J, J, rtol=0, atol=1e-15)
        est.update(np.array([1e-2, 0.0]), np.ones(4))
        assert est.last_status in (UpdateStatus.UPDATED, UpdateStatus.FALLBACK)


def test_paper_pinv_equals_numpy_pinv():
    rng = np.random.default_rng(23)
    for _ in range(300):
        p, q = rng.integers(1, 7, size=2)
        A = np.outer(rng.normal(size=p), rng.normal(size=q)) * 10.0 ** rng.uniform(-6, 6)
        if rng.random() < 0.3:
            A = rng.normal(size=(p, q))
        ref = np.linalg.pinv(A, rcond=max(A.shape) * np.finfo(float).eps)
        np.testing.assert_allclose(updates._pinv(A), ref, rtol=0, atol=1e-13 * np.abs(ref).max())
    np.testing.assert_array_equal(updates._pinv(np.zeros((3, 2))), np.zeros((2, 3)))
    for _ in range(300):  # the closed form for outer products, as the paper forms use it
        p, q = rng.integers(1, 7, size=2)
        a, b = rng.normal(size=p), rng.normal(size=q) * 10.0 ** rng.uniform(-100, 100)
        ref = np.linalg.pinv(np.outer(a, b), rcond=max(p, q) * np.finfo(float).eps)
        np.testing.assert_allclose(updates._pinv_outer(a, b), ref, rtol=0,
                                   atol=1e-13 * np.abs(ref).max())
    np.testing.assert_array_equal(updates._pinv_outer(np.zeros(3), np.ones(2)), np.zeros((2, 3)))


def test_rls_without_eigendecomposition_equals_the_clipped_form():
    """The clip of P's eigenvalues is skipped when P is already inside [p_min, p_max]: the
    result equals the always-clipped formula to rounding."""
    rng = np.random.default_rng(24)
    J, P = rng.normal(size=(4, 3)), 1e3 * np.eye(3)
    for _ in range(50):
        u, y = 1e-2 * rng.normal(size=3), rng.normal(size=4)
        J_new, P_new = updates.rls(J, P, u, y, forgetting=0.95)
        r = y - J @ u
        k = P @ u / (0.95 + u @ P @ u)
        P_ref = (P - np.outer(k, P @ u)) / 0.95
        w, V = np.linalg.eigh(0.5 * (P_ref + P_ref.T))
        P_ref = (V * np.clip(w, 0.0, 1e9)) @ V.T
        np.testing.assert_allclose(J_new, J + np.outer(r, k), atol=1e-12)
        np.testing.assert_allclose(P_new, P_ref, rtol=1e-10, atol=1e-10 * np.abs(P_ref).max())
        J, P = J_new, P_new
