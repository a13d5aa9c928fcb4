"""``optimize_metric``: what a job returns to Hydra's sweeper (a summary metric or an expression).

``optimize_metric`` names a summary metric (``steps``) or gives an arithmetic expression of
them (``steps + 300 * (1 - success_rate)``). :func:`evaluate` reads it with :mod:`ast` and
evaluates only numbers, names from the summary, ``+ - * / **``, unary ``+ -`` and
parentheses; anything else (a call, an attribute, a subscript, a comparison) is refused, so
a config value is never executed as Python.
"""

from __future__ import annotations

import ast
import math
import operator
from typing import Any

_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
        ast.Div: operator.truediv, ast.Pow: operator.pow, ast.USub: operator.neg,
        ast.UAdd: operator.pos}


def evaluate(expr: str, values: dict[str, Any]) -> float:
    """Evaluate ``expr`` (+, -, *, /, ** and parentheses over numbers and names from
    ``values``). KeyError: a name not in ``values``; ValueError: an element that is not
    allowed, or a value that is not a number; SyntaxError: not an expression."""

    def ev(node: ast.AST) -> float:
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
            return float(node.value)
        if isinstance(node, ast.Name):
            if node.id not in values:
                raise KeyError(f"no metric {node.id!r} in the summary")
            return float(values[node.id])
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.operand))
        raise ValueError(f"unsupported expression element {ast.dump(node)[:60]}")

    return ev(ast.parse(expr, mode="eval"))


def objective(cfg: Any, summary: dict[str, Any]) -> Any:
    """What the Hydra task function returns: the summary dict, or with ``optimize_metric``
    set a float: that summary metric, or an arithmetic expression of summary metrics such as
    ``steps + 300 * (1 - success_rate)``. If the job failed, or the value is missing or not
    finite, this raises (after the job's run is closed): Hydra records the job as failed and
    an Optuna sweeper marks the trial failed and goes on (``max_failure_rate``)."""
    expr = cfg.get("optimize_metric") if hasattr(cfg, "get") else None
    if not expr:
        return summary
    if summary.get("status") == "FAILED":
        raise RuntimeError(f"job failed, no objective: {summary.get('error')}")
    try:
        value = float(evaluate(str(expr), summary))
    except (KeyError, TypeError, ValueError, ZeroDivisionError, SyntaxError,
            OverflowError) as exc:
        raise ValueError(f"optimize_metric {expr!r}: {exc} (summary keys: "
                         f"{', '.join(sorted(summary))})") from None
    if not math.isfinite(value):
        raise ValueError(f"optimize_metric {expr!r} = {value} (not finite)")
    return value
