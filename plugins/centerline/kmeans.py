"""Centerline ``kmeans``: k-means clustering of the rod's pixels ("CL" in the paper, Sec. 5.1).

The mask's pixels (stride-subsampled to ``max_pixels``) are clustered into ``n_clusters``
centres (0: ``n_points``). The centres come out unordered; they are ordered
with the shared MST-backbone ordering (``ordering.order_points``), then the pipeline extends
the ends to the rod's tips and resamples to ``n_points`` equidistant points.

``backend: numpy`` (default) runs the same Lloyd iterations as scikit-learn's ``lloyd``
algorithm (assign each pixel to its nearest centre, move each centre to the mean of its
pixels; an empty cluster keeps its centre) vectorised in NumPy: scikit-learn's per-call
overhead (input validation, OpenMP thread-pool setup) costs 5-100 ms per frame on a small
loaded machine, which is more than the clustering itself. ``backend: sklearn`` uses
``sklearn.cluster.KMeans`` (``minibatch: true``: ``MiniBatchKMeans``) with the same init.

``init: route`` (default) starts the centres in order along the route through the mask's
skeleton (crossings and gaps resolved, :mod:`.route`) and runs ``route_max_iter`` Lloyd
iterations, each pixel's centre searched near its previous one; ``init: spread`` starts from
pixels spread evenly along the pixels' MST chain (the same start as the SOM, so one Lloyd
run of few iterations converges) and ``init: k-means++`` is scikit-learn's default seeding,
both with ``max_iter`` iterations.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import ordering
from .pipeline import BaseExtractor, ExtractorConfig, subsample
from .route import SKELETON, route_labels, route_node_guess

__all__ = ["KMeansConfig", "KMeansExtractor"]


@dataclass
class KMeansConfig(ExtractorConfig):
    max_pixels: int = 800
    n_clusters: int = 0  # 0: max(n_points, route length / cluster_spacing_px) (route init)
    cluster_spacing_px: float = 20.0  # n_clusters = 0 and init route only; 0: n_points
    pixels_per_node: int = 12  # route start: at least this many pixels per node (subsample)
    init: str = "route"  # route | spread | k-means++
    max_iter: int = 10
    # route start: at most this many Lloyd iterations (the centres start on the rod; mean
    # 8.3 iterations with 10 on the mbest_s1 masks). 8: real coverage worst 0.957 ->
    # 0.960, sim errors within +0.002 px (bench_centerline, 20 frames per level); 5 saves
    # twice as much (worst 0.974, gap masks' worst 0.897 -> 0.923) but some sim clutter
    # errors grow by up to 0.013 px
    route_max_iter: int = 8
    tol: float = 1e-3
    backend: str = "numpy"  # numpy | sklearn
    search_window: int = 3  # route init: a pixel's centre searched within +-3 of the last
    guess_min_nodes: int = 64  # route init, more centres: first search from the route (som)
    minibatch: bool = False  # sklearn only
    seed: int = 0

    def validate(self) -> None:
        super().validate()
        if self.init not in ("route", "spread", "k-means++"):
            raise ValueError(f"init {self.init!r} not in ('route', 'spread', 'k-means++')")
        if self.n_clusters != 0 and self.n_clusters < 3:
            raise ValueError(f"n_clusters must be 0 (= n_points) or >= 3, got {self.n_clusters}")
        if self.backend not in ("numpy", "sklearn"):
            raise ValueError(f"backend {self.backend!r} not in ('numpy', 'sklearn')")
        if self.max_iter < 1 or self.route_max_iter < 1:
            raise ValueError(f"max_iter and route_max_iter must be >= 1, got "
                             f"{self.max_iter}, {self.route_max_iter}")


def lloyd(X: np.ndarray, C: np.ndarray, max_iter: int, tol: float, window: int = 0,
          lab0: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """Lloyd's k-means. X: (M, 2) data, C: (K, 2) initial centres. Stops when no centre moves
    by more than ``tol`` x the data's standard deviation. Returns (centres (K, 2), iterations).

    ``window`` > 0 (centres started in order along the rod): after the first iteration each
    pixel's centre is searched among the ``window`` neighbours (in the initial order) of
    its previous one (``ordering.chain_assign``), as in ``som.batch_som``; ``lab0`` (M,):
    a start for the first iteration's search too (``route.route_node_guess``)."""
    X = np.asarray(X, dtype=np.float64)
    C = np.array(C, dtype=np.float64, copy=True)
    K = len(C)
    X32 = X.astype(np.float32)
    scale = float(np.sqrt(X.var(axis=0).sum())) or 1.0
    lim = tol * scale
    n_it = 0
    lab = lab0 if window > 0 else None
    # once per call, not per iteration: contiguous columns (the bincount weights, the
    # float32 coordinates) and the windowed search's (K, 2 window + 1) candidate table
    # (the same table and float32 arithmetic as ``ordering.chain_assign``, so the same
    # labels)
    x0 = np.ascontiguousarray(X[:, 0])
    x1 = np.ascontiguousarray(X[:, 1])
    xu = np.ascontiguousarray(X32[:, 0, None])
    xv = np.ascontiguousarray(X32[:, 1, None])
    cand = None
    if window > 0:
        cand = np.clip(np.arange(K)[:, None] + np.arange(-window, window + 1)[None, :], 0,
                       K - 1)
    for n_it in range(1, max_iter + 1):  # noqa: B007 - the count is returned
        if cand is not None and lab is not None:
            # rows gathered with np.take (a third of the cost of fancy indexing here);
            # cand[lab, j] = clip(lab + j - window, 0, K - 1)
            Wf = C.astype(np.float32)
            du = np.take(Wf[cand, 0], lab, axis=0)
            du -= xu
            du *= du
            dv = np.take(Wf[cand, 1], lab, axis=0)
            dv -= xv
            dv *= dv
            du += dv
            lab = lab + np.argmin(du, axis=1)
            lab -= window
            np.clip(lab, 0, K - 1, out=lab)
        elif cand is not None:  # the first search, exact
            lab = ordering.chain_assign(X32, C, None, window)
        else:
            C32 = C.astype(np.float32)
            du = xu - C32[None, :, 0]
            dv = xv - C32[None, :, 1]
            lab = np.argmin(du * du + dv * dv, axis=1)
        cnt = np.bincount(lab, minlength=K).astype(float)
        s0 = np.bincount(lab, weights=x0, minlength=K)
        s1 = np.bincount(lab, weights=x1, minlength=K)
        if cnt.all():
            new = np.empty_like(C)
            new[:, 0] = s0 / cnt
            new[:, 1] = s1 / cnt
        else:  # an empty cluster keeps its centre
            ok = cnt > 0
            new = C.copy()
            new[ok, 0] = s0[ok] / cnt[ok]
            new[ok, 1] = s1[ok] / cnt[ok]
        shift = float(np.max(np.abs(new - C)))
        C = new
        if shift <= lim:
            break
    return C, n_it


class KMeansExtractor(BaseExtractor):
    """k-means ("CL") centerline extractor; see the module docstring."""

    Config = KMeansConfig

    @property
    def uses_route(self) -> bool:
        return self.cfg.init == "route"

    def _curve(self, X: np.ndarray, prep: Any, info: dict, frac: float = 1.0,
               rt: Any = None) -> np.ndarray:
        from .som import mst_init

        c = self.cfg
        k = int(round((c.n_clusters or c.n_points) * frac))
        if rt is not None and c.n_clusters == 0 and c.cluster_spacing_px > 0:
            # a long rod gets more centres (and pixels), so chords stay on the rod
            k_len = int(round(ordering.arc_length(rt.points)[-1] / c.cluster_spacing_px))
            k = max(k, k_len)
        if rt is not None and len(X) < c.pixels_per_node * k:
            X = subsample(rt.pixels, max(c.max_pixels, c.pixels_per_node * k))
        Xu = np.unique(X, axis=0) if len(X) < 4 * k else X
        k = max(3, min(k, len(Xu)))
        info["n_clusters"] = int(k)
        if rt is not None:
            # centres start on the route and keep its order; a centre on a bridged gap
            # (no pixels) stays where the route put it
            C0 = ordering.resample(rt.points, k)
            fixed = route_labels(rt, k) != SKELETON
            if c.backend == "numpy":
                guess = None
                if k > c.guess_min_nodes:
                    guess = route_node_guess(rt.points, Xu, k, max(1, int(rt.width)))
                C, n_it = lloyd(Xu, C0, c.route_max_iter, c.tol, c.search_window, guess)
            else:
                C, n_it = self._sklearn(Xu, C0, k, c.route_max_iter)  # centre i stays i
            C[fixed] = C0[fixed]
            info["kmeans_iter"] = n_it
            return C
        if c.backend == "numpy":
            if c.init == "spread":
                C0 = mst_init(Xu, k)
            else:
                from sklearn.cluster import kmeans_plusplus

                C0, _ = kmeans_plusplus(Xu, k, random_state=c.seed)
            C, n_it = lloyd(Xu, C0, c.max_iter, c.tol)
            info["kmeans_iter"] = n_it
            return C[ordering.order_points(C)]
        C, info["kmeans_iter"] = self._sklearn(
            Xu, mst_init(Xu, k) if c.init == "spread" else "k-means++", k)
        return C[ordering.order_points(C)]

    def _sklearn(self, X: np.ndarray, init: Any, k: int, max_iter: int | None = None
                 ) -> tuple[np.ndarray, int]:
        from sklearn.cluster import KMeans, MiniBatchKMeans

        c = self.cfg
        max_iter = c.max_iter if max_iter is None else max_iter
        cls = MiniBatchKMeans if c.minibatch else KMeans
        kw = {"n_init": 1} if not c.minibatch else {"n_init": 1, "batch_size": 1024}
        km = cls(n_clusters=k, init=init, max_iter=max_iter, tol=c.tol,
                 random_state=c.seed, **kw)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # ConvergenceWarning on duplicate points
            km.fit(X)
        return np.asarray(km.cluster_centers_, dtype=float), int(getattr(km, "n_iter_", 0))
