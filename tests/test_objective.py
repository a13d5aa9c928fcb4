"""``optimize_metric``'s expression evaluator (rodexp.objective): values, precedence, refusals."""

import math

import pytest
from omegaconf import OmegaConf

from rodexp.objective import evaluate, objective

VALUES = {"steps": 30.0, "success_rate": 0.9, "final_T3": 0.02, "n": 4}


@pytest.mark.parametrize(("expr", "expected"), [
    ("steps", 30.0),
    ("steps + 300 * (1 - success_rate)", 60.0),
    ("(steps + 300) * (1 - success_rate)", 33.0),
    ("-steps + 2 ** 3", -22.0),
    ("2 ** 3 ** 2", 512.0),  # ** is right-associative, as in Python
    ("steps / n - +1", 6.5),
    ("final_T3 * 1e3", 20.0),
])
def test_evaluate_gives_python_arithmetic(expr, expected):
    assert evaluate(expr, VALUES) == pytest.approx(expected, rel=1e-12)
    assert evaluate(expr, VALUES) == pytest.approx(eval(expr, {}, dict(VALUES)), rel=1e-12)  # noqa: S307


@pytest.mark.parametrize("expr", [
    "__import__('os').system('true')", "steps.real", "max(steps, 1)", "steps < 3",
    "[steps]", "steps if n else 0", "'text'", "lambda: 1", "VALUES['steps']",
])
def test_evaluate_refuses_everything_but_arithmetic(expr):
    with pytest.raises((ValueError, KeyError)):
        evaluate(expr, VALUES)


def test_evaluate_names_the_missing_metric():
    with pytest.raises(KeyError, match="'nope'"):
        evaluate("steps + nope", VALUES)


def test_objective_errors_name_the_expression_and_the_keys():
    summary = {"steps": 30.0, "success_rate": 0.9}
    for bad, why in (("steps +", "invalid syntax"), ("steps / 0", "division"),
                     ("nope", "no metric 'nope'")):
        with pytest.raises(ValueError, match=why) as info:
            objective(OmegaConf.create({"optimize_metric": bad}), summary)
        assert repr(bad) in str(info.value) and "steps, success_rate" in str(info.value)
    with pytest.raises(ValueError, match="not finite"):
        objective(OmegaConf.create({"optimize_metric": "steps * 1e308 * 10"}), summary)
    assert math.isclose(objective(OmegaConf.create({"optimize_metric": "steps * 2"}), summary),
                        60.0)
