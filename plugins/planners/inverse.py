"""Inverse models: an estimate of the gripper pose r (q,) that makes a shape, learned from the
library (shapes with the poses that made them). No rod model and no camera calibration: only
the recorded pairs.

* :func:`nearest_index`: the library shape nearest to a query (features or centerline).
* :class:`RidgeInverse`: ridge regression r = W x + r0 from a shape vector x (the flattened
  centerline, or the features), alpha chosen on a held-out part of the library. Linear in
  the centerline is the right family for the grasped DOFs: where a gripper holds the rod,
  the rod's end is the gripper's position, and its end tangent follows the gripper's angle,
  so a pose is (close to) a linear function of the end points of the shape, in metres or
  in the pixels of a camera looking at the plane (an affine image of it). An optional
  k-nearest-neighbour correction adds the mean residual of the k library shapes nearest to
  the query, for what is not linear (large angles, lens distortion).
"""

from __future__ import annotations

import numpy as np

__all__ = ["nearest_index", "RidgeInverse"]


def nearest_index(X: np.ndarray, x: np.ndarray, k: int = 1) -> np.ndarray:
    """Indices of the ``k`` rows of X (M, d) nearest to x (d,), nearest first."""
    d2 = np.einsum("ij,ij->i", X - x, X - x)
    k = min(int(k), len(d2))
    idx = np.argpartition(d2, k - 1)[:k] if k < len(d2) else np.arange(len(d2))
    return idx[np.argsort(d2[idx])]


class RidgeInverse:
    """r = W^T (x - x_mean) / x_scale + r_mean, fitted by ridge regression.

    ``fit(X (M, d), R (M, q))``: inputs centred and divided by one global scale (their RMS),
    alpha from ``alphas`` by the mean squared pose error (in units of ``dof_scale``, i.e. in
    steps) on a held-out fraction ``holdout`` (seeded), then refitted on everything.
    ``predict(x (d,)) -> r (q,)``.
    """

    def __init__(self, alphas=(1e-8, 1e-6, 1e-4, 1e-2, 1.0), holdout: float = 0.1,
                 seed: int = 0, knn: int = 0) -> None:
        self.alphas = tuple(float(a) for a in alphas)
        self.holdout = float(holdout)
        self.seed = int(seed)
        self.knn = int(knn)

    @staticmethod
    def _solve(U, sv, Vt, Y, alpha):
        # W = V diag(sv / (sv^2 + alpha)) U^T Y  (SVD of the centred, scaled inputs)
        return Vt.T @ ((sv / (sv**2 + alpha))[:, None] * (U.T @ Y))

    def fit(self, X: np.ndarray, R: np.ndarray, dof_scale: np.ndarray) -> RidgeInverse:
        X = np.asarray(X, dtype=float)
        R = np.asarray(R, dtype=float)
        if X.ndim != 2 or R.ndim != 2 or len(X) != len(R) or len(X) < 4:
            raise ValueError(f"RidgeInverse.fit needs X (M, d), R (M, q) with M >= 4, got "
                             f"{X.shape} and {R.shape}")
        self.dof_scale_ = np.asarray(dof_scale, dtype=float)
        self.x_mean_ = X.mean(axis=0)
        self.x_scale_ = float(np.sqrt(np.mean((X - self.x_mean_) ** 2))) or 1.0
        self.r_mean_ = R.mean(axis=0)
        Xn = (X - self.x_mean_) / self.x_scale_
        Yn = (R - self.r_mean_) / self.dof_scale_
        rng = np.random.default_rng(self.seed)
        perm = rng.permutation(len(X))
        n_val = max(1, int(round(self.holdout * len(X)))) if len(self.alphas) > 1 else 0
        val, tr = perm[:n_val], perm[n_val:]
        best = self.alphas[0]
        if n_val:
            U, sv, Vt = np.linalg.svd(Xn[tr], full_matrices=False)
            errs = [float(np.mean((Xn[val] @ self._solve(U, sv, Vt, Yn[tr], a) - Yn[val]) ** 2))
                    for a in self.alphas]
            best = self.alphas[int(np.argmin(errs))]
            self.val_rmse_steps_ = float(np.sqrt(min(errs)))
        U, sv, Vt = np.linalg.svd(Xn, full_matrices=False)
        self.alpha_ = best
        self.W_ = self._solve(U, sv, Vt, Yn, best)
        if self.knn > 0:
            self.X_ = Xn
            self.residual_ = Yn - Xn @ self.W_
        return self

    def predict(self, x: np.ndarray) -> np.ndarray:
        xn = (np.asarray(x, dtype=float).reshape(-1) - self.x_mean_) / self.x_scale_
        y = xn @ self.W_
        if self.knn > 0:
            y = y + self.residual_[nearest_index(self.X_, xn, self.knn)].mean(axis=0)
        return self.r_mean_ + y * self.dof_scale_
