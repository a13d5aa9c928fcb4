"""PCA shape features: the paper's baseline (Sec. 4.1, Fig. 1, 7; k = p).

    s = (c - mean_) @ components_.T            (/ sqrt(explained_variance_) if whiten)
    c_hat = s @ components_ + mean_            (s * sqrt(explained_variance_) if whiten)

c: (2N,) flattened centerline [u1, v1, ...], s: (p,), components_: (p, 2N). Fitting uses
scikit-learn's PCA (full SVD, deterministic sign convention); encode and decode are the two
lines above in NumPy, so a single centerline encodes in microseconds. Shapes accepted are
described in :mod:`rodexp.plugins.features.base`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .base import FeaturesBase, FeaturesInputError
from .serialization import (
    FeaturesFileError,
    check_meta,
    check_shape,
    make_meta,
    read_npz,
    save_npz,
    seal,
    verify_sha256,
)


class PCAFeatures(FeaturesBase):
    """Linear shape features from principal component analysis.

    Learned: ``mean_ (2N,)``, ``components_ (p, 2N)``, ``explained_variance_ (p,)``,
    ``explained_variance_ratio_ (p,)``, ``n_points_`` (N).
    """

    default_name = "pca"

    @dataclass
    class Config:
        p: int = 4  # latent size k = p
        whiten: bool = False  # scale features to unit variance on the training set
        seed: int = 0  # passed to sklearn (only randomised solvers use it)

        def validate(self) -> None:
            if self.p < 1:
                raise ValueError(f"p must be >= 1, got {self.p}")

    n_points_: int | None = None

    def _fit(self, C: np.ndarray) -> None:
        from sklearn.decomposition import PCA

        M, D = C.shape
        if self.p > min(M, D):
            raise FeaturesInputError(
                f"features {self.name!r}: p = {self.p} needs at least p centerlines and "
                f"2N >= p coordinates; got C of shape {C.shape}"
            )
        pca = PCA(
            n_components=self.p, whiten=self.cfg.whiten, svd_solver="full",
            random_state=self.cfg.seed,
        )
        pca.fit(C)
        self._set(
            mean=pca.mean_, components=pca.components_,
            explained_variance=pca.explained_variance_,
            explained_variance_ratio=pca.explained_variance_ratio_,
        )

    def _set(self, mean, components, explained_variance, explained_variance_ratio) -> None:
        self.mean_ = np.ascontiguousarray(mean, dtype=np.float64)
        self.components_ = np.ascontiguousarray(components, dtype=np.float64)
        self.explained_variance_ = np.asarray(explained_variance, dtype=np.float64)
        self.explained_variance_ratio_ = np.asarray(explained_variance_ratio, dtype=np.float64)
        if self.cfg.whiten:
            # guard rank-deficient data: a zero-variance direction maps to s = 0
            sd = np.sqrt(self.explained_variance_)
            self._scale = np.where(sd > 0, sd, 1.0)
        else:
            self._scale = None
        self._components_t = np.ascontiguousarray(self.components_.T)
        self.n_points_ = self.mean_.shape[0] // 2

    def _encode(self, C: np.ndarray) -> np.ndarray:
        S = (C - self.mean_) @ self._components_t
        if self._scale is not None:
            S /= self._scale
        return S

    def _decode(self, S: np.ndarray) -> np.ndarray:
        if self._scale is not None:
            S = S * self._scale
        return S @ self.components_ + self.mean_

    # -- files -----------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write a pickle-free ``.npz`` (``.npz`` appended if missing), sealed with the
        SHA-256 of its content (:func:`~.serialization.seal`); return its path."""
        self._check_fitted()
        meta = make_meta("pca", self._config_dict(), n_points=self.n_points_, p=self.p)
        arrays = {
            "mean": self.mean_, "components": self.components_,
            "explained_variance": self.explained_variance_,
            "explained_variance_ratio": self.explained_variance_ratio_,
        }
        return save_npz(path, seal(meta, arrays), arrays)

    @classmethod
    def load(cls, path: str | Path) -> PCAFeatures:
        """Read a file written by :meth:`save`; checks format, version, array shapes and the
        checksum (FeaturesFileError naming the file)."""
        meta, arrays = read_npz(path)
        check_meta(meta, "pca", path)
        obj = cls(**meta["config"])
        N, p = int(meta["n_points"]), int(meta["p"])
        if p != obj.p:
            raise FeaturesFileError(f"{path}: metadata says p = {p} but its config says {obj.p}")
        expected: dict[str, tuple[int, ...]] = {
            "mean": (2 * N,), "components": (p, 2 * N), "explained_variance": (p,),
            "explained_variance_ratio": (p,),
        }
        for key, shape in expected.items():
            if key not in arrays:
                raise FeaturesFileError(f"{path}: array {key!r} is missing")
            check_shape(key, arrays[key], shape, path)
        verify_sha256(meta, arrays, path)
        obj._set(**{k: arrays[k] for k in expected})
        return obj
