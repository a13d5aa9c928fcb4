"""Normalisation of centerlines before a network (the paper does not describe one).

rodexp's choice, used by the DAE: subtract the per-coordinate mean of the training set and
divide by ONE global scalar, the largest absolute centred coordinate seen in training::

    c_n = (c - mean_) / scale_          mean_: (2N,),  scale_ = max |C - mean_|  (scalar)

so the centred training coordinates lie in [-1, 1]. Why this and not per-coordinate
standardisation or min-max scaling to (0, 1):

- One scalar for all coordinates keeps the geometry: u and v, and all points, are scaled
  alike, so the MSE in normalised space is the pixel (or metre) MSE divided by ``scale_**2``
  and training minimises exactly the reconstruction error that is reported.
- Per-coordinate scaling divides by each coordinate's spread; a clamped rod end that never
  moves (the static end in the paper's simulation) has zero spread, and the division blows
  up noise or fails. One global scalar has no such degenerate case.
- The decoder ends in a LINEAR layer on these normalised coordinates. A sigmoid output (the
  paper's eq. for g) would need targets in (0, 1) and saturates near the ends of the range,
  so the extreme shapes of the training set are reproduced worst and any shape slightly
  outside it cannot be reproduced at all; a linear output has neither problem.
"""

from __future__ import annotations

import numpy as np


def fit_center_scale(C: np.ndarray) -> tuple[np.ndarray, float]:
    """Per-coordinate mean ``(2N,)`` and global scale (max |C - mean|, >= tiny) of ``C (M, 2N)``."""
    mean = C.mean(axis=0)
    scale = float(np.max(np.abs(C - mean)))
    if not np.isfinite(scale) or scale <= 1e-12 * max(1.0, float(np.max(np.abs(mean)))):
        scale = 1.0  # all training shapes identical: nothing to scale
    return mean, scale


def normalize(C: np.ndarray, mean: np.ndarray, scale: float) -> np.ndarray:
    """``(C - mean) / scale``, C: (M, 2N)."""
    return (C - mean) / scale


def denormalize(Cn: np.ndarray, mean: np.ndarray, scale: float) -> np.ndarray:
    """Inverse of :func:`normalize`."""
    return Cn * scale + mean
