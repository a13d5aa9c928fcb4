"""Two measurements every estimator is held to: recovery of a linear map, and cost per update.

* :func:`recovery_errors`: the recovery rule of the contract suite (issue 15). A random
  linear map ``J_true: (p, q)`` with standard normal entries; the estimator starts from
  ``J0 = J_true + noise * N(0, 1)`` and sees ``n_moves`` moves ``u`` of fixed length
  ``move_m`` (1 cm) in uniformly random directions with ``y = J_true u``; the figure is the
  relative Frobenius error ``|J - J_true| / |J_true|`` after the last move, one per draw.
  Draw ``d`` of shape ``(p, q)`` is seeded ``[seed, p, q, d]``, so every estimator sees the
  same maps, starts and moves.
* :func:`update_times_us`: wall time of single ``update`` calls in microseconds, on a
  stream of 1 cm moves of a fixed random map with small noise (so that no update is
  skipped). Used by the ``bench_loop`` task; never asserted in a test.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["recovery_errors", "update_times_us"]


def recovery_errors(
    make: Callable[[], Any],
    p: int,
    q: int,
    *,
    n_draws: int = 40,
    n_moves: int = 60,
    noise: float = 0.3,
    move_m: float = 0.01,
    seed: int = 0,
) -> np.ndarray:
    """Relative error ``|J - J_true|_F / |J_true|_F`` after ``n_moves`` moves, per draw.

    make: builds a fresh estimator (``reset`` / ``update`` / ``J``). Returns (n_draws,).
    """
    errs = np.empty(n_draws)
    for d in range(n_draws):
        rng = np.random.default_rng([seed, p, q, d])
        J_true = rng.normal(size=(p, q))
        est = make()
        est.reset(J_true + noise * rng.normal(size=(p, q)))
        for _ in range(n_moves):
            x = rng.normal(size=q)
            u = move_m * x / np.linalg.norm(x)
            est.update(u, J_true @ u)
        errs[d] = np.linalg.norm(est.J - J_true) / np.linalg.norm(J_true)
    return errs


def update_times_us(
    make: Callable[[], Any],
    p: int,
    q: int,
    *,
    n_updates: int = 2000,
    warmup: int = 100,
    noise: float = 1e-4,
    move_m: float = 0.01,
    seed: int = 0,
) -> np.ndarray:
    """Wall time of each of ``n_updates`` ``update`` calls (after ``warmup`` untimed ones),
    in microseconds: (n_updates,)."""
    rng = np.random.default_rng([seed, p, q])
    J_true = rng.normal(size=(p, q))
    n = n_updates + warmup
    X = rng.normal(size=(n, q))
    U = move_m * X / np.linalg.norm(X, axis=1, keepdims=True)
    Y = U @ J_true.T + noise * move_m * rng.normal(size=(n, p))
    est = make()
    est.reset(J_true + 0.3 * rng.normal(size=(p, q)))
    out = np.empty(n_updates)
    clock = time.perf_counter
    for i in range(n):
        u, y = U[i], Y[i]
        t0 = clock()
        est.update(u, y)
        dt = clock() - t0
        if i >= warmup:
            out[i - warmup] = dt * 1e6
    return out
