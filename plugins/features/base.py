"""What every shape-feature plugin shares: input checks, shape conventions, fitted state.

Contract (DESIGN.md): ``fit(C) -> self``, ``encode(C) -> S (M, p)``, ``decode(S) -> C (M, 2N)``.

Shapes accepted (N points per centerline, p latent features):

- ``fit(C)``: ``C`` of shape ``(M, 2N)``, rows flattened as ``[u1, v1, u2, v2, ...]``
  (``C = centerlines.reshape(M, -1)``), or the unflattened ``(M, N, 2)``.
- ``encode(C)``: as in ``fit`` and returns ``(M, p)``; for convenience also ONE centerline,
  ``(2N,)`` or ``(N, 2)`` (what the servo loop holds each step), which returns ``(p,)``.
  A 2-D input whose second axis is ``2N`` is always read as a batch.
- ``decode(S)``: ``(M, p)`` returns ``(M, 2N)``; a single ``(p,)`` returns ``(2N,)``.

Outputs are float64 NumPy arrays. Inputs must be real and finite: NaN or inf fails with
:class:`FeaturesInputError` (a ``ValueError``) naming the problem and what is allowed.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from rodexp.interfaces import Plugin, RodexpError


class FeaturesInputError(RodexpError, ValueError):
    """A centerline or feature array of the wrong shape, dtype or with NaN / inf values."""


class NotFittedError(RodexpError, RuntimeError):
    """``encode`` / ``decode`` / ``save`` called before ``fit`` (or ``load``)."""


def _as_float_array(x: Any, what: str) -> np.ndarray:
    try:
        arr = np.asarray(x)
    except Exception as exc:  # noqa: BLE001 - re-raised with context
        raise FeaturesInputError(f"{what} must be an array of real numbers: {exc}") from None
    if arr.dtype == object or not (
        np.issubdtype(arr.dtype, np.floating)
        or np.issubdtype(arr.dtype, np.integer)
        or arr.dtype == np.bool_
    ):
        raise FeaturesInputError(
            f"{what} must hold real numbers (float or int), got dtype {arr.dtype}"
        )
    arr = arr.astype(np.float64, copy=False)
    if not np.isfinite(arr).all():
        n_nan = int(np.isnan(arr).sum())
        n_inf = int(np.isinf(arr).sum())
        raise FeaturesInputError(
            f"{what} contains {n_nan} NaN and {n_inf} inf value(s); only finite values are "
            "allowed (drop or repair frames whose centerline extraction failed)"
        )
    return arr


def check_fit_input(C: Any, plugin: str) -> np.ndarray:
    """Validate training centerlines; return ``(M, 2N)`` float64."""
    arr = _as_float_array(C, f"features {plugin!r}: fit(C) input")
    if arr.ndim == 3 and arr.shape[2] == 2:
        arr = arr.reshape(arr.shape[0], -1)
    if arr.ndim != 2:
        raise FeaturesInputError(
            f"features {plugin!r}: fit(C) needs C of shape (M, 2N) (flattened centerlines "
            f"[u1, v1, u2, v2, ...]) or (M, N, 2), got shape {arr.shape}"
        )
    M, D = arr.shape
    if D < 2 or D % 2:
        raise FeaturesInputError(
            f"features {plugin!r}: fit(C) needs an even number 2N >= 2 of columns "
            f"(u, v per point), got shape {arr.shape}"
        )
    if M < 2:
        raise FeaturesInputError(
            f"features {plugin!r}: fit(C) needs at least 2 centerlines, got {M}"
        )
    return arr


class FeaturesBase(Plugin):
    """Base of the shape-feature plugins (see the module docstring for the shapes).

    Subclasses implement ``_fit(C2d)``, ``_encode(C2d) -> (M, p)`` and
    ``_decode(S2d) -> (M, 2N)`` on validated 2-D float64 arrays, and set ``n_points_`` in fit.
    """

    #: name used in messages when the plugin was built directly, not via the registry
    default_name = "features"

    def __init__(self, cfg: Any = None, **params: Any) -> None:
        super().__init__(cfg, **params)
        check = getattr(self.cfg, "validate", None)
        if callable(check):
            check()

    # -- public contract -------------------------------------------------------------------
    @property
    def p(self) -> int:
        """Latent size (from the config)."""
        return int(self.cfg.p)

    @property
    def name(self) -> str:
        return self.plugin_name or self.default_name

    def is_fitted(self) -> bool:
        return getattr(self, "n_points_", None) is not None

    def fit(self, C: Any) -> FeaturesBase:
        """Learn the features from training centerlines ``C (M, 2N)``; return ``self``."""
        arr = check_fit_input(C, self.name)
        self._fit(arr)
        return self

    def encode(self, C: Any) -> np.ndarray:
        """Centerlines ``(M, 2N)`` or ``(M, N, 2)`` -> ``(M, p)``.

        Convenience for the servo loop: ONE centerline ``(2N,)`` or ``(N, 2)`` -> ``(p,)``.
        """
        self._check_fitted()
        D = 2 * self.n_points_
        arr = _as_float_array(C, f"features {self.name!r}: encode input")
        if arr.ndim == 1 and arr.shape[0] == D:
            return self._encode(arr[None, :])[0]
        if arr.ndim == 2 and arr.shape[1] == D:
            return self._encode(arr)
        if arr.ndim == 2 and arr.shape == (self.n_points_, 2):
            return self._encode(arr.reshape(1, D))[0]
        if arr.ndim == 3 and arr.shape[1:] == (self.n_points_, 2):
            return self._encode(arr.reshape(arr.shape[0], D))
        raise FeaturesInputError(
            f"features {self.name!r}: encode got shape {arr.shape}; fitted for N = "
            f"{self.n_points_} points, allowed: (M, {D}), (M, {self.n_points_}, 2), one "
            f"centerline ({D},) or ({self.n_points_}, 2)"
        )

    def decode(self, S: Any) -> np.ndarray:
        """Features ``(M, p)`` -> flattened centerlines ``(M, 2N)``; ``(p,)`` -> ``(2N,)``."""
        self._check_fitted()
        arr = _as_float_array(S, f"features {self.name!r}: decode input")
        if arr.ndim == 1 and arr.shape[0] == self.p:
            return self._decode(arr[None, :])[0]
        if arr.ndim == 2 and arr.shape[1] == self.p:
            return self._decode(arr)
        raise FeaturesInputError(
            f"features {self.name!r}: decode got shape {arr.shape}; allowed: (M, {self.p}) or "
            f"({self.p},) with p = {self.p}"
        )

    # -- helpers ---------------------------------------------------------------------------
    def _check_fitted(self) -> None:
        if not self.is_fitted():
            raise NotFittedError(
                f"features {self.name!r} is not fitted: call fit(C) first (or load a saved model)"
            )

    def _config_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self.cfg)

    # -- to implement ----------------------------------------------------------------------
    def _fit(self, C: np.ndarray) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _encode(self, C: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _decode(self, S: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError
