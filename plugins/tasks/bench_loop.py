"""Task ``bench_loop``: the cost of the control step's plugins, and estimator recovery.

    rodexp task=bench_loop
    rodexp task=bench_loop "++task.variants={sr1_tau0: {name: sr1, tau: 0.0}}"

1. Cost. For every registered estimator (``estimators``; empty = all, except those that
   need a backend, such as the finite-difference ``oracle``, whose cost is the simulator's)
   and every shape ``(p, q)`` of ``shapes`` (default 4 x 2, 6 x 6, 4 x 6): the wall time of
   ``n_updates`` single ``update`` calls on a stream of 1 cm moves
   (:func:`rodexp.plugins.estimators.benchmark.update_times_us`), logged as
   ``update_us_<name>_<p>x<q>`` (median) and ``update_us_p90_<name>_<p>x<q>``. The same
   for every registered controller (``controllers``; empty = all): ``command(s, s*, J)``
   with a random J of that shape, ``command_us_<name>_<p>x<q>`` and
   ``command_us_p90_<name>_<p>x<q>``; a controller that keeps the backend's limits
   (``accepts_constraints``, the QP MPC) also with limits like the dual-arm layout's near
   its stretch limit (:func:`bench_constraints`), as ``<name>_limits``. Summary:
   ``update_us_max_median`` (the largest median over estimators and shapes) and
   ``command_us_max_median``.
   The control step (issue 17's figure): for every estimator and shape, one
   ``update(u, y)`` followed by ``step_controller.command(s, s*, J)`` (with the limits of
   :func:`bench_constraints` when the controller keeps limits, as the servo loop passes
   them), timed together: ``step_us_<name>_<p>x<q>``, ``step_us_p90_<name>_<p>x<q>`` and
   ``step_us_max_median``. A controller with a warm-started QP (the MPC's ``warm_start``)
   also logs the fraction of its QP solves that the warm start solved (quadprog skipped):
   ``warm_accept_command_<name>_limits_<p>x<q>`` and ``warm_accept_step_<name>_<p>x<q>``
   (``"++task.step_params={warm_start: true}"`` for the step's MPC).
   The commands of these benches are independent random errors, so the active limits
   change from call to call more than in a servo loop (a harder case for the warm start).
2. Recovery (``recovery: true``). For every estimator and every shape of
   ``recovery_shapes`` (4 x 2, 3 x 3, 4 x 6, 6 x 6): the contract suite's recovery rule
   (:func:`rodexp.plugins.estimators.benchmark.recovery_errors`, ``recovery_draws`` draws
   of 60 moves of 1 cm from the true map plus noise 0.3), logged as
   ``recovery_median_<name>_<p>x<q>``, ``recovery_worst_<name>_<p>x<q>`` and
   ``recovery_pass_<name>_<p>x<q>`` (fraction of draws <= ``recovery_tol``).

``variants`` adds named configurations beside the registered plugins, e.g. the previous
SR1/DFP/BFGS design ``{sr1_tau0: {name: sr1, tau: 0.0}}``; a variant whose ``name`` is an
estimator is benchmarked as one, a controller name as a controller.

Everything is also written to ``bench_loop.json`` and a table ``bench_loop.md``. Timing
numbers depend on the machine and its load (logged as ``load_avg_1min`` where the system
reports it); they are logged, never asserted.
"""

from __future__ import annotations

import difflib
import functools
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rodexp import registry
from rodexp.interfaces import Plugin
from rodexp.plugins.estimators.benchmark import recovery_errors, update_times_us

__all__ = ["BenchLoopTask"]


@dataclass
class BenchLoopConfig:
    """estimators / controllers: names to benchmark (empty: every registered one);
    shapes: (p, q) pairs for the cost; n_updates: timed calls per estimator and shape
    (after ``warmup`` untimed ones), n_commands likewise for controllers;
    recovery: also run the recovery rule at ``recovery_shapes`` with ``recovery_draws``
    draws and tolerance ``recovery_tol``; variants: extra named configurations
    ``{label: {name: <plugin>, <param>: <value>, ...}}``; step_controller: the controller
    of the control-step figure (update + command; empty: not timed), step_params its
    parameters (e.g. ``{warm_start: true}``); seed: None = the run's seed."""

    estimators: list[str] = field(default_factory=list)
    controllers: list[str] = field(default_factory=list)
    shapes: list[list[int]] = field(default_factory=lambda: [[4, 2], [6, 6], [4, 6]])
    n_updates: int = 2000
    n_commands: int = 2000
    warmup: int = 100
    recovery: bool = True
    recovery_shapes: list[list[int]] = field(
        default_factory=lambda: [[4, 2], [3, 3], [4, 6], [6, 6]]
    )
    recovery_draws: int = 40
    recovery_tol: float = 1e-2
    variants: dict[str, dict[str, Any]] = field(default_factory=dict)
    step_controller: str = "mpc"
    step_params: dict[str, Any] = field(default_factory=dict)
    seed: int | None = None

    def validate(self) -> None:
        for key in ("shapes", "recovery_shapes"):
            for s in getattr(self, key):
                if len(s) != 2 or min(s) < 1:
                    raise ValueError(f"{key}: every entry must be [p, q] with p, q >= 1, got {s}")
        if min(self.n_updates, self.n_commands) < 10 or self.warmup < 0:
            raise ValueError("n_updates and n_commands must be >= 10 and warmup >= 0")
        if self.recovery_draws < 1 or not self.recovery_tol > 0:
            raise ValueError("recovery_draws must be >= 1 and recovery_tol > 0")
        for kind in ("estimator", "controller"):
            names = self.estimators if kind == "estimator" else self.controllers
            known = registry.available(kind)
            for n in names:
                if n not in known:
                    close = difflib.get_close_matches(str(n), known, n=1)
                    hint = f" (did you mean {close[0]!r}?)" if close else ""
                    raise ValueError(f"{kind}s: unknown {kind} {n!r}{hint}; registered: "
                                     f"{', '.join(known)}")
        known = registry.available("controller")
        if self.step_controller and self.step_controller not in known:
            raise ValueError(f"step_controller: unknown controller {self.step_controller!r}; "
                             f"registered: {', '.join(known)} (or empty: not timed)")
        for label, spec in self.variants.items():
            if "name" not in spec:
                raise ValueError(f"variants.{label}: needs a 'name' (the plugin to configure)")
            _variant_kind(label, spec)


def _variant_kind(label: str, spec: dict[str, Any]) -> str:
    name = str(spec["name"])
    for kind in ("estimator", "controller"):
        if name in registry.available(kind):
            return kind
    raise ValueError(
        f"variants.{label}: {name!r} is neither a registered estimator "
        f"({', '.join(registry.available('estimator'))}) nor a controller "
        f"({', '.join(registry.available('controller'))})"
    )


def bench_constraints(q: int, rng: np.random.Generator) -> Any:
    """Limits like the dual-arm layout's near its stretch limit: a box of +-5 cm around the
    pose, 1 cm / 0.1 rad steps, and the distance between two grippers (x, y of DOFs 0, 1
    and q-3, q-2; a single gripper against a fixed clamp when q < 6) 3 mm inside its limit,
    so that the distance binds on part of the commands."""
    from rodexp.interfaces import DistanceLimit, StepConstraints

    M = np.zeros((2, q))
    if q >= 6:
        M[0, 0], M[1, 1], M[0, q - 3], M[1, q - 2] = -1.0, -1.0, 1.0, 1.0
    else:
        M[0, 0], M[1, min(1, q - 1)] = 1.0, 1.0
    d = rng.normal(size=2)
    d = 0.789 * d / np.linalg.norm(d)
    max_step = np.full(q, 0.01)
    return StepConstraints(np.full(q, -0.05), np.full(q, 0.05), np.zeros((0, q)), np.zeros(0),
                           max_step, distances=(DistanceLimit(M, d, 0.792),))


def _command_times_us(ctrl: Any, p: int, q: int, n: int, warmup: int, seed: int,
                      constrained: bool = False) -> np.ndarray:
    import time

    rng = np.random.default_rng([seed, p, q, 1])
    J = rng.normal(size=(p, q))
    S = 0.1 * rng.normal(size=(n + warmup, p))
    s_star = 0.1 * rng.normal(size=p)
    kw = {"constraints": bench_constraints(q, rng)} if constrained else {}
    out = np.empty(n)
    clock = time.perf_counter
    for i in range(n + warmup):
        t0 = clock()
        ctrl.command(S[i], s_star, J, **kw)
        dt = clock() - t0
        if i >= warmup:
            out[i - warmup] = dt * 1e6
    return out


def _step_times_us(make_est: Any, ctrl: Any, p: int, q: int, n: int, warmup: int,
                   seed: int) -> np.ndarray:
    """Wall time (us) of one control step, ``J = est.update(u, y)`` then
    ``ctrl.command(s, s*, J)``, on the stream of 1 cm moves of ``update_times_us``; with
    the limits of :func:`bench_constraints` when the controller keeps limits: (n,)."""
    import time

    rng = np.random.default_rng([seed, p, q])
    J_true = rng.normal(size=(p, q))
    X = rng.normal(size=(n + warmup, q))
    U = 0.01 * X / np.linalg.norm(X, axis=1, keepdims=True)
    Y = U @ J_true.T + 1e-6 * rng.normal(size=(n + warmup, p))
    S = 0.1 * rng.normal(size=(n + warmup, p))
    s_star = 0.1 * rng.normal(size=p)
    kw = ({"constraints": bench_constraints(q, rng)}
          if getattr(ctrl, "accepts_constraints", False) else {})
    est = make_est()
    est.reset(J_true + 0.3 * rng.normal(size=(p, q)))
    out = np.empty(n)
    clock = time.perf_counter
    for i in range(n + warmup):
        t0 = clock()
        J = est.update(U[i], Y[i])
        ctrl.command(S[i], s_star, J, **kw)
        dt = clock() - t0
        if i >= warmup:
            out[i - warmup] = dt * 1e6
    return out


def _warm_counts(ctrl: Any) -> tuple[int, int]:
    """(n_solves, n_accepted) of a controller's warm start (``active_``; (0, 0) without)."""
    warm = getattr(ctrl, "active_", None)
    return (warm.n_solves, warm.n_accepted) if warm is not None else (0, 0)


def _accept_rate(before: tuple[int, int], after: tuple[int, int]) -> float | None:
    """The fraction of QP solves between two counts that the warm start solved; None when
    the controller made none (no warm start, or no limits)."""
    n = after[0] - before[0]
    return (after[1] - before[1]) / n if n else None


class BenchLoopTask(Plugin):
    """Cost of one estimator update and one controller command per shape (module docstring)."""

    Config = BenchLoopConfig

    def _plugins(self) -> tuple[dict[str, tuple], dict[str, tuple]]:
        c = self.cfg
        ests: dict[str, tuple] = {}
        for n in c.estimators or registry.available("estimator"):
            if getattr(registry.get_class("estimator", n), "needs_backend", False):
                continue
            ests[n] = (n, {})
        ctrls = {n: (n, {}) for n in (c.controllers or registry.available("controller"))}
        for label, spec in c.variants.items():
            params = {k: v for k, v in dict(spec).items() if k != "name"}
            target = ests if _variant_kind(label, spec) == "estimator" else ctrls
            target[label] = (str(spec["name"]), params)
        return ests, ctrls

    def run(self, ctx: Any) -> dict[str, float]:
        c = self.cfg
        seed = int(c.seed if c.seed is not None else (getattr(ctx, "seed", 0) or 0))
        ests, ctrls = self._plugins()
        rows: list[dict[str, Any]] = []
        metrics: dict[str, float] = {}
        skipped: list[str] = [
            n for n in (c.estimators or registry.available("estimator"))
            if getattr(registry.get_class("estimator", n), "needs_backend", False)
        ]
        for label, (name, params) in ests.items():
            for p, q in c.shapes:
                make = functools.partial(registry.create, "estimator", name, **params)
                t = update_times_us(make, p, q, n_updates=c.n_updates, warmup=c.warmup,
                                    seed=seed)
                rows.append({"kind": "estimator", "label": label, "p": p, "q": q,
                             "median_us": float(np.median(t)),
                             "p90_us": float(np.percentile(t, 90))})
        for label, (name, params) in ctrls.items():
            for p, q in c.shapes:
                ctrl = registry.create("controller", name, **params)
                t = _command_times_us(ctrl, p, q, c.n_commands, c.warmup, seed)
                rows.append({"kind": "controller", "label": label, "p": p, "q": q,
                             "median_us": float(np.median(t)),
                             "p90_us": float(np.percentile(t, 90))})
                if getattr(ctrl, "accepts_constraints", False):  # with the backend's limits
                    n0 = _warm_counts(ctrl)
                    t = _command_times_us(ctrl, p, q, c.n_commands, c.warmup, seed, True)
                    rows.append({"kind": "controller", "label": f"{label}_limits", "p": p,
                                 "q": q, "median_us": float(np.median(t)),
                                 "p90_us": float(np.percentile(t, 90)),
                                 "warm_accept": _accept_rate(n0, _warm_counts(ctrl))})
        steps: list[dict[str, Any]] = []
        if c.step_controller:
            ctrl = registry.create("controller", c.step_controller, **dict(c.step_params))
            for label, (name, params) in ests.items():
                for p, q in c.shapes:
                    make = functools.partial(registry.create, "estimator", name, **params)
                    n0 = _warm_counts(ctrl)
                    t = _step_times_us(make, ctrl, p, q, c.n_updates, c.warmup, seed)
                    steps.append({"kind": "step", "label": label, "p": p, "q": q,
                                  "median_us": float(np.median(t)),
                                  "p90_us": float(np.percentile(t, 90)),
                                  "warm_accept": _accept_rate(n0, _warm_counts(ctrl))})
        for r in rows + steps:
            tag = {"estimator": "update_us", "controller": "command_us", "step": "step_us"}[
                r["kind"]]
            shape = f"{r['p']}x{r['q']}"
            metrics[f"{tag}_{r['label']}_{shape}"] = r["median_us"]
            metrics[f"{tag}_p90_{r['label']}_{shape}"] = r["p90_us"]
            if r.get("warm_accept") is not None:
                metrics[f"warm_accept_{tag.split('_')[0]}_{r['label']}_{shape}"] = r[
                    "warm_accept"]
        for kind, tag in (("estimator", "update_us"), ("controller", "command_us"),
                          ("step", "step_us")):
            med = [r["median_us"] for r in rows + steps if r["kind"] == kind]
            if med:
                metrics[f"{tag}_max_median"] = float(max(med))

        recovery: list[dict[str, Any]] = []
        if c.recovery:
            for label, (name, params) in ests.items():
                for p, q in c.recovery_shapes:
                    make = functools.partial(registry.create, "estimator", name, **params)
                    e = recovery_errors(make, p, q, n_draws=c.recovery_draws, seed=seed)
                    rec = {"label": label, "p": p, "q": q, "median": float(np.median(e)),
                           "worst": float(np.max(e)), "pass": float(np.mean(e <= c.recovery_tol))}
                    recovery.append(rec)
                    shape = f"{p}x{q}"
                    for k in ("median", "worst", "pass"):
                        metrics[f"recovery_{k}_{label}_{shape}"] = rec[k]
        try:
            metrics["load_avg_1min"] = float(os.getloadavg()[0])
        except OSError:
            pass
        ctx.log_dict({"seed": seed, "cost": rows, "control_step": steps,
                      "step_controller": c.step_controller, "recovery": recovery,
                      "skipped_estimators": skipped, "summary": metrics}, "bench_loop.json")
        ctx.log_text(self._markdown(rows + steps, recovery, skipped, c.recovery_tol,
                                    c.step_controller), "bench_loop.md")
        return metrics

    @staticmethod
    def _markdown(rows: list[dict], recovery: list[dict], skipped: list[str], tol: float,
                  step_controller: str = "") -> str:
        out = ["# bench_loop", ""]
        for kind, what in (("estimator", "update"), ("controller", "command"),
                           ("step", f"control step (update + {step_controller} command)")):
            sel = [r for r in rows if r["kind"] == kind]
            if not sel:
                continue
            shapes = list(dict.fromkeys(f"{r['p']}x{r['q']}" for r in sel))
            title = "estimator" if kind == "step" else kind
            out += [f"## {title}: one {what}, median / p90 (us)", "",
                    "| " + title + " | " + " | ".join(shapes) + " |",
                    "|---|" + "---|" * len(shapes)]
            for label in dict.fromkeys(r["label"] for r in sel):
                cells = {f"{r['p']}x{r['q']}": f"{r['median_us']:.1f} / {r['p90_us']:.1f}"
                         for r in sel if r["label"] == label}
                out.append(f"| {label} | " + " | ".join(cells.get(s, "") for s in shapes) + " |")
            out.append("")
        if skipped:
            out += [f"Not timed (need a backend): {', '.join(skipped)}.", ""]
        if recovery:
            shapes = list(dict.fromkeys(f"{r['p']}x{r['q']}" for r in recovery))
            out += [f"## recovery: relative error after 60 moves, median / worst draw "
                    f"(fraction <= {tol:g})", "",
                    "| estimator | " + " | ".join(shapes) + " |", "|---|" + "---|" * len(shapes)]
            for label in dict.fromkeys(r["label"] for r in recovery):
                cells = {f"{r['p']}x{r['q']}": f"{r['median']:.1e} / {r['worst']:.1e} "
                         f"({r['pass']:.2f})" for r in recovery if r["label"] == label}
                out.append(f"| {label} | " + " | ".join(cells.get(s, "") for s in shapes) + " |")
        return "\n".join(out) + "\n"
