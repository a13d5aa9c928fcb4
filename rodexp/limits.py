"""Limits on a motion increment: saturation per DOF and the clamp onto a feasible set.

The one place for both; the loop (:func:`rodexp.loop.saturate`), the simulator
(``plugins/backends/sim``) and the UR5's safety layer use them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["saturate_to", "clamp_on_segment"]


def saturate_to(
    u: np.ndarray, limits: Any, mode: str = "scale", slack: float = 0.0
) -> tuple[np.ndarray, bool]:
    """Limit a command to ``|u_i| <= limits_i``, u and limits (q,) (m or rad per step).

    ``scale`` divides the whole command by its worst ratio ``max_i |u_i| / limits_i`` (the
    direction kept), ``clip`` clips each DOF on its own; a command whose worst ratio is at
    most ``1 + slack`` passes unchanged. The one implementation of saturation: the loop
    (:func:`rodexp.loop.saturate`) and the UR5's safety layer (its speed limit) both use it.
    Returns (u_saturated, was_saturated); a non-finite command raises ValueError.
    """
    u = np.asarray(u, dtype=float)
    bound = 1.0 + slack
    if u.ndim == 1 and u.size <= 8:
        # a few DOFs: plain Python floats cost a fraction of the NumPy calls below
        lims = limits.tolist() if isinstance(limits, np.ndarray) else list(limits)
        ul = u.tolist()
        if len(lims) == len(ul) and all(type(x) in (float, int) and x > 0 for x in lims):
            if not all(map(math.isfinite, ul)):
                raise ValueError(f"controller produced a non-finite command {u!r}")
            worst = max(map(lambda x, lim: abs(x) / lim, ul, lims), default=0.0)
            if worst <= bound:
                return u, False
            if mode == "scale":
                return u / worst, True
            if mode == "clip":
                return np.array(list(map(lambda x, lim: min(max(x, -lim), lim), ul, lims))), True
            raise ValueError(f"saturation mode {mode!r} not in ('scale', 'clip')")
    if not np.all(np.isfinite(u)):
        raise ValueError(f"controller produced a non-finite command {u!r}")
    limits = np.asarray(limits, dtype=float)
    ratio = np.abs(u) / limits
    worst = float(ratio.max()) if ratio.size else 0.0
    if worst <= bound:
        return u, False
    if mode == "scale":
        return u / worst, True
    if mode == "clip":
        return np.clip(u, -limits, limits), True
    raise ValueError(f"saturation mode {mode!r} not in ('scale', 'clip')")


def clamp_on_segment(
    r0: np.ndarray, r1: np.ndarray, low: np.ndarray, high: np.ndarray,
    feasible: Callable[[np.ndarray], bool], iters: int = 50,
) -> np.ndarray:
    """The pose nearest ``r1`` on the segment from ``r0`` (feasible) to ``r1`` clipped to the
    box [low, high] (q,) that ``feasible`` accepts: the clipped ``r1`` itself when feasible,
    else by bisection on the segment (``iters`` halvings: 2^-50 of its length). Exact for a
    convex feasible set, which the backends' workspace boxes and distance limits are."""
    r1 = np.clip(r1, low, high)
    if feasible(r1):
        return r1
    lo, hi = 0.0, 1.0
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if feasible(r0 + mid * (r1 - r0)):
            lo = mid
        else:
            hi = mid
    return r0 + lo * (r1 - r0)
