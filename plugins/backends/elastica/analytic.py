"""Closed-form static shapes of an inextensible planar elastica, to check both rod physics.

* :func:`clamped_buckling`: both ends clamped along +x, ``d`` apart on a rod of length L, the
  first (symmetric, stable) buckling mode. The shape is four quarter-waves of the inflectional
  elastica: with ``m = k^2`` the elliptic parameter, ``K``, ``E`` the complete integrals and
  ``lambda = 4 K / L``,

      d / L = 2 E / K - 1,       theta(s) = 2 arcsin(k sn(lambda s | m)),
      x(s) = 2 E(am(lambda s) | m) / lambda - s,     y(s) = 2 k (1 - cn(lambda s | m)) / lambda,

  so the midpoint deflection is ``y(L/2) = 4 k / lambda = L k / K`` (0.3143 L at d = 0.7 L).
* :func:`circular_arc`: ends clamped on a circle (a pure end moment ``EI phi / L``, no
  force): the arc of radius ``L / phi`` that turns by ``phi``.

Points are at equal arc length (``n`` of them, ends included), the layout of a centerline.
"""

from __future__ import annotations

import numpy as np

__all__ = ["clamped_buckling", "buckling_parameter", "circular_arc", "arc_end_pose"]


def buckling_parameter(d_ratio: float) -> float:
    """Elliptic parameter m = k^2 of the first clamped-clamped mode at end distance
    ``d_ratio`` x L (0 < d_ratio < 1)."""
    from scipy.optimize import brentq
    from scipy.special import ellipe, ellipk

    if not 0.0 < d_ratio < 1.0:
        raise ValueError(f"end distance ratio must be in (0, 1), got {d_ratio}")
    # 2E/K - 1 falls from 1 (m = 0, straight) to -1 (m = 1)
    return float(brentq(lambda m: 2.0 * ellipe(m) / ellipk(m) - 1.0 - d_ratio,
                        1e-14, 1.0 - 1e-14, xtol=1e-15, rtol=1e-15))


def clamped_buckling(d_ratio: float, length_m: float = 1.0, n: int = 101) -> np.ndarray:
    """(n, 2) first buckling mode, ends clamped at (0, 0) and (d, 0) along +x, bulging to
    +y (module docstring)."""
    from scipy.special import ellipeinc, ellipj, ellipk

    m = buckling_parameter(d_ratio)
    k = np.sqrt(m)
    lam = 4.0 * ellipk(m) / length_m
    s = np.linspace(0.0, length_m, n)
    _, cn, _, am = ellipj(lam * s, m)
    x = 2.0 * ellipeinc(am, m) / lam - s
    y = 2.0 * k * (1.0 - cn) / lam
    return np.stack([x, y], axis=1)


def circular_arc(phi_rad: float, length_m: float = 1.0, n: int = 101) -> np.ndarray:
    """(n, 2) arc from (0, 0) along +x turning counter-clockwise by ``phi_rad`` over
    ``length_m`` (a straight line for phi = 0)."""
    s = np.linspace(0.0, length_m, n)
    if phi_rad == 0.0:
        return np.stack([s, np.zeros_like(s)], axis=1)
    R = length_m / phi_rad
    return np.stack([R * np.sin(s / R), R * (1.0 - np.cos(s / R))], axis=1)


def arc_end_pose(phi_rad: float, length_m: float = 1.0) -> list[float]:
    """End 1's pose (x, y, theta) of :func:`circular_arc`."""
    end = circular_arc(phi_rad, length_m, 2)[-1]
    return [float(end[0]), float(end[1]), float(phi_rad)]
