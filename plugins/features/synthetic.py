"""Synthetic centerlines for tests and demos: a smooth 2-parameter family of planar curves.

Each curve has length ``length`` and starts at ``origin`` heading along +u; its tangent angle
along the normalised arc length t in [0, 1] is

    theta(t) = bend * (a * sin(pi t) + b * sin(2 pi t)),     (a, b) ~ U[-1, 1]^2

so the shapes form a 2-D manifold in R^{2N}, curved (nonlinear in a, b) for bend > 0: PCA
with p = 2 cannot reproduce it exactly, a nonlinear autoencoder can in principle.
"""

from __future__ import annotations

import numpy as np


def curve_family(
    M: int, N: int = 50, *, bend: float = 1.5, length: float = 300.0,
    origin: tuple[float, float] = (170.0, 240.0), seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Return ``C (M, 2N)`` flattened [u1, v1, ...] and the parameters ``ab (M, 2)``."""
    rng = np.random.default_rng(seed)
    ab = rng.uniform(-1.0, 1.0, size=(M, 2))
    t = np.linspace(0.0, 1.0, N)
    theta = bend * (ab[:, :1] * np.sin(np.pi * t) + ab[:, 1:] * np.sin(2 * np.pi * t))
    ds = length / (N - 1)
    # trapezoidal integration of (cos, sin) of the tangent angle: equidistant points
    mid = 0.5 * (theta[:, 1:] + theta[:, :-1])
    u = np.concatenate([np.zeros((M, 1)), np.cumsum(np.cos(mid) * ds, axis=1)], axis=1)
    v = np.concatenate([np.zeros((M, 1)), np.cumsum(np.sin(mid) * ds, axis=1)], axis=1)
    pts = np.stack([u + origin[0], v + origin[1]], axis=2)  # (M, N, 2)
    return pts.reshape(M, 2 * N), ab


def mean_point_error(C: np.ndarray, C_hat: np.ndarray) -> float:
    """Mean Euclidean distance per point between ``C`` and ``C_hat`` (both (M, 2N))."""
    d = (np.asarray(C) - np.asarray(C_hat)).reshape(len(C), -1, 2)
    return float(np.linalg.norm(d, axis=2).mean())
