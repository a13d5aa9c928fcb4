"""rodexp.qp: the warm-started active set against quadprog (the same minimiser to rounding)."""

import numpy as np
import pytest

from rodexp.interfaces import DistanceLimit, StepConstraints
from rodexp.qp import ActiveSet, _active_set_solve, _quadprog, _rows_of, solve_qp, solve_within


def _problem(rng, q, m):
    """A random strictly convex QP with bounds and m rows around u = 0 (zero feasible)."""
    R = rng.normal(size=(q + 2, q))
    P = R.T @ R + 1e-3 * np.eye(q)
    c = rng.normal(size=q)
    lower, upper = -rng.uniform(0.05, 0.5, q), rng.uniform(0.05, 0.5, q)
    A, b = rng.normal(size=(m, q)), rng.uniform(0.0, 0.3, m)
    return P, c, lower, upper, A, b


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.mark.parametrize("q,m", [(2, 0), (2, 1), (6, 1), (6, 3)])
def test_an_accepted_guess_is_quadprogs_minimiser_and_satisfies_kkt(q, m):
    """Every guess (right, wrong, empty, random) either gives quadprog's minimiser to 1e-9
    relative, with dual and primal feasibility, or is refused (None)."""
    rng = np.random.default_rng(100 * q + m)
    n_acc = n_right = 0
    for _ in range(150):
        P, c, lower, upper, A, b = _problem(rng, q, m)
        ref, iact = _quadprog(P, c, lower, upper, A, b)
        rows = _rows_of(iact)
        n_rows = 2 * q + m
        guesses = [rows, (), tuple(sorted(rng.choice(n_rows, size=rng.integers(1, 3),
                                                      replace=False).tolist()))]
        for k, guess in enumerate(guesses):
            u, W = _active_set_solve(P, c, lower, upper, A, b, guess, tries=1)
            if u is None:
                assert k != 0 or len(rows) > q  # the right active set is always accepted
                continue
            n_acc += 1
            n_right += k == 0
            assert _rel(u, ref) < 1e-9
            assert np.all(u >= lower - 1e-12) and np.all(u <= upper + 1e-12)
            if m:
                assert np.all(A @ u <= b + 1e-12)
            assert W == guess
    assert n_right == 150 and n_acc > 150  # some wrong or empty guesses are right too


def test_a_wrong_guess_is_refused_not_returned():
    """Unconstrained minimiser outside the box: the empty guess must be refused with one try,
    and the corrected guess (the violated bound joins) is accepted with two."""
    P, c = np.eye(2), np.array([2.0, 0.1])
    lower, upper = np.full(2, -1.0), np.full(2, 1.0)
    A, b = np.zeros((0, 2)), np.zeros(0)
    assert _active_set_solve(P, c, lower, upper, A, b, (), tries=1)[0] is None
    u, W = _active_set_solve(P, c, lower, upper, A, b, (), tries=2)
    np.testing.assert_allclose(u, [1.0, 0.1], rtol=0, atol=1e-15)
    assert W == (2,)  # row 2 = u_0 <= upper_0
    # a guess with a negative multiplier (pushing u_1 up against a bound it leaves) is refused
    assert _active_set_solve(P, c, lower, upper, A, b, (2, 3), tries=1)[0] is None


def test_not_positive_definite_goes_to_the_solver():
    P = np.array([[1.0, 2.0], [2.0, 1.0]])  # indefinite
    cons = StepConstraints(np.full(2, -1.0), np.full(2, 1.0), np.zeros((0, 2)), np.zeros(0),
                           np.full(2, 10.0))
    assert _active_set_solve(P, np.ones(2), cons.lower, cons.upper, cons.A, cons.b, ())[0] is None


def _dual_arm_like(rng, q=6, slack=0.003):
    M = np.zeros((2, q))
    M[0, 0], M[1, 1], M[0, q - 3], M[1, q - 2] = -1.0, -1.0, 1.0, 1.0
    d = rng.normal(size=2)
    d = (0.792 - slack) * d / np.linalg.norm(d)
    return StepConstraints(np.full(q, -0.05), np.full(q, 0.05), np.zeros((0, q)), np.zeros(0),
                           np.full(q, 0.01), distances=(DistanceLimit(M, d, 0.792),))


def test_solve_within_warm_equals_cold_and_counts():
    """A slowly moving stream of QPs (as a servo loop makes): the warm start is accepted on
    most solves and every step equals the quadprog-only step to 1e-9 relative."""
    rng = np.random.default_rng(5)
    q = 6
    cons = _dual_arm_like(rng)
    R = rng.normal(size=(6, q))
    P = 30.0 * R.T @ R + 1e-4 * np.eye(q)
    warm = ActiveSet()
    c = rng.normal(size=q)
    for _ in range(300):
        c = c + 0.05 * rng.normal(size=q)
        u_warm = solve_within(P, c, cons, warm=warm)
        u_cold = solve_within(P, c, cons)
        assert _rel(u_warm, u_cold) < 1e-9
        assert cons.violation(u_warm) <= 1e-12
    assert warm.n_solves >= 300
    assert warm.accept_rate > 0.8, warm


def test_solve_qp_with_warm_start_keeps_an_infeasible_problem_infeasible():
    """Rows that leave no feasible point: the guess is never accepted (it cannot be primal
    feasible), quadprog says None."""
    q = 2
    cons = StepConstraints(np.full(q, -1.0), np.full(q, 1.0), np.array([[1.0, 0.0]]),
                           np.array([-2.0]), np.full(q, 1.0))
    warm = ActiveSet()
    for guess in [(), (4,), (0, 4)]:
        warm.rows[0] = guess
        assert solve_qp(np.eye(q), np.ones(q), cons, warm=warm) is None
    assert warm.n_accepted == 0


def test_a_guess_for_other_rows_is_cut_not_an_error():
    """The rows change between solves (a distance limit with |d| = 0 has no rows; another
    q): indices beyond the rows are dropped from the guess."""
    P, c = np.eye(2), np.array([0.5, 0.1])
    lower, upper = np.full(2, -1.0), np.full(2, 1.0)
    u, W = _active_set_solve(P, c, lower, upper, np.zeros((0, 2)), np.zeros(0), (12, 7))
    np.testing.assert_allclose(u, c, rtol=0, atol=1e-15)
    assert W == ()


def test_after_two_refused_guesses_only_every_fourth_solve_tries_one():
    """Independent random problems (the active rows change at every call): after two refused
    guesses the solver is called directly, with a guess again at every fourth solve; the
    results are the solver's either way."""
    warm = ActiveSet()
    tried = [warm.worth_trying(0) for _ in range(2)]
    warm.misses[0] = 2
    pattern = []
    for _ in range(8):
        ok = warm.worth_trying(0)
        pattern.append(ok)
        if ok:
            warm.misses[0] += 1  # refused again
    assert tried == [True, True]
    assert pattern == [False, False, True, False, False, False, True, False]
    assert warm.n_skipped == 6
    rng = np.random.default_rng(9)
    cons = _dual_arm_like(rng)
    warm, q = ActiveSet(), 6
    for _ in range(100):
        R = rng.normal(size=(6, q))
        P, c = 30.0 * R.T @ R + 1e-4 * np.eye(q), 3.0 * rng.normal(size=q)
        assert _rel(solve_within(P, c, cons, warm=warm), solve_within(P, c, cons)) < 1e-9
    assert warm.n_skipped > 0 and warm.n_solves + warm.n_skipped >= 100
