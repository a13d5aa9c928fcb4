"""Centerline ``som``: a 1-D self-organising map on the rod's pixels (the paper's method, Sec. 3.1).

A chain of ``n_nodes`` nodes is trained on the mask's pixel coordinates (stride-subsampled
to ``max_pixels``). ``n_nodes: 0`` (default) takes ``n_points`` nodes, or one node per
``node_spacing_px`` of the initial chain's length if that is more (a long cable, e.g. 3000 px
in a real photograph, would otherwise get 60 px chords that cut its bends; the pixel budget
then grows to 12 per node).

* ``backend: numpy`` (default): batch SOM, vectorised. Each iteration assigns every pixel to
  its nearest node and sets node j to sum_i h(j, bmu_i) x_i / sum_i h(j, bmu_i) with the
  Gaussian neighbourhood h(j, k) = exp(-(j - k)^2 / (2 sigma^2)) of the chain index, sigma
  decaying geometrically from ``sigma_start`` to ``sigma_end``. Kohonen's batch rule; the
  same fixed points as minisom's online rule, about 100x faster here.
* ``backend: minisom``: the paper's toolbox (``MiniSom(1, n_nodes, 2).train_batch``),
  ``minisom_iterations`` single-sample updates. Slow (tens of ms); for comparison.

Initialisation: ``init: mst`` (default) orders about ``1.5 n_nodes`` pixels along the MST backbone
(ordering.order_points) and resamples that chain to ``n_nodes`` nodes, so the map starts
unfolded and few iterations suffice; ``init: line`` spreads the nodes along the pixels'
principal axis (the textbook start; needs more iterations and can fold on U shapes);
``init: auto`` (default) is ``mst`` unless the rod mask has a hole (a self-crossing rod
closes a loop): then the MST cannot tell the branches at a crossing apart, and the map
starts from the skeleton walked straight through the crossings (``thinning.skeleton_curve``)
with the short schedule (``last_info_["skeleton_init"] = True``).
``tracking: true`` warm-starts from the previous frame's map with ``tracking_iterations``
iterations at the small end of the sigma schedule (the rod moves little between frames).

Ordering: a trained 1-D SOM is topologically ordered along its chain, so the node order is
used as is -- unless ``ordering.chain_is_folded`` flags it (a gap much longer than the median
node spacing, or a chain much longer than the MST order of the same nodes), in which case the
nodes are re-ordered with ``ordering.order_points``, and that order is kept if it is at least
10 % shorter (``last_info_["reordered"] = True``; a rod that really crosses itself keeps the
SOM's chain order, which follows the rod through the crossing).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from . import ordering
from .mask import mask_loops
from .pipeline import BaseExtractor, ExtractorConfig, subsample
from .route import SKELETON, route_labels, route_node_guess

__all__ = ["SOMConfig", "SOMExtractor", "batch_som"]


@dataclass
class SOMConfig(ExtractorConfig):
    max_pixels: int = 600  # the SOM needs few samples per node; fewer pixels = faster
    n_nodes: int = 0  # 0: max(n_points, rod length / node_spacing_px)
    node_spacing_px: float = 20.0  # n_nodes = 0 only; 0: always n_points nodes
    pixels_per_node: int = 12  # route start: at least this many pixels per node (subsample)
    iterations: int = 5
    sigma_start: float = 1.5
    sigma_end: float = 0.5
    init: str = "route"  # route | auto (mst; the route when the mask has loops) | mst | line
    tracking: bool = False
    tracking_iterations: int = 3
    backend: str = "numpy"  # numpy | minisom
    search_window: int = 3  # route start: best-matching node searched within +-3 of the last
    # route start with more nodes than this: the first search starts at each pixel's node
    # along the route (route.route_node_guess) instead of an exact search over all nodes
    # (a k-d tree: 1 ms for 2300 pixels and 200 nodes); up to this many, all distances
    guess_min_nodes: int = 64
    minisom_iterations: int = 3000
    learning_rate: float = 0.5  # minisom only
    seed: int = 0

    def validate(self) -> None:
        super().validate()
        if self.backend not in ("numpy", "minisom"):
            raise ValueError(f"backend {self.backend!r} not in ('numpy', 'minisom')")
        if self.init not in ("route", "auto", "mst", "line"):
            raise ValueError(f"init {self.init!r} not in ('route', 'auto', 'mst', 'line')")
        if self.n_nodes != 0 and self.n_nodes < 3:
            raise ValueError(f"n_nodes must be 0 (= n_points) or >= 3, got {self.n_nodes}")
        if self.iterations < 1 or self.tracking_iterations < 1:
            raise ValueError("iterations and tracking_iterations must be >= 1")
        if not self.sigma_start >= self.sigma_end > 0:
            raise ValueError("need sigma_start >= sigma_end > 0")


_H_CACHE: dict[tuple[int, float], np.ndarray] = {}


def _neighbourhood(K: int, sigma: float) -> np.ndarray:
    """(K, K) h(j, k) = exp(-(j - k)^2 / (2 sigma^2)) (cached: the schedule repeats)."""
    key = (K, sigma)
    h = _H_CACHE.get(key)
    if h is None:
        idx = np.arange(K, dtype=float)
        h = np.exp(-((idx[:, None] - idx[None, :]) ** 2) / (2.0 * sigma * sigma))
        if len(_H_CACHE) >= 32:
            _H_CACHE.clear()
        _H_CACHE[key] = h
    return h


def batch_som(X: np.ndarray, W: np.ndarray, sigmas, fixed: np.ndarray | None = None,
              window: int = 0, bmu0: np.ndarray | None = None) -> np.ndarray:
    """Batch 1-D SOM. X: (M, 2) data, W: (K, 2) initial chain, sigmas: one neighbourhood width
    per iteration; ``fixed`` (K,) bool: nodes that keep their initial place (a bridged
    gap has no pixels to pull them). Returns the trained (K, 2) chain.

    ``window`` > 0 (fast path for a warm start): after the first iteration, each pixel's
    best-matching node is searched among the nodes within ``window`` chain indices of its
    previous one (``ordering.chain_assign``) instead of among all K. The same result as
    the full search while no best-matching node moves farther than that along the chain in
    one iteration -- true for a chain started on the rod with a small neighbourhood
    (``tests/plugins/test_centerline_route.py`` compares the two). ``bmu0`` (M,) (with
    ``window``): a start for the first iteration's search too (``route.route_node_guess``),
    instead of the exact nearest node."""
    X = np.asarray(X, dtype=np.float32)
    W = np.array(W, dtype=np.float64, copy=True)
    W0 = W.copy()
    pin = fixed is not None and bool(np.any(fixed))
    K = len(W)
    xu, xv = X[:, 0, None], X[:, 1, None]
    # the bincount weights as bincount converts them (float64, contiguous), once per call
    x0 = X[:, 0].astype(np.float64)
    x1 = X[:, 1].astype(np.float64)
    bmu = bmu0 if window > 0 else None
    for sigma in sigmas:
        if window > 0:
            bmu = ordering.chain_assign(X, W, bmu, window)
        else:
            # squared distances without BLAS (tiny 2-D products: threads only cost here)
            Wf = W.astype(np.float32)
            du = xu - Wf[None, :, 0]
            dv = xv - Wf[None, :, 1]
            bmu = np.argmin(du * du + dv * dv, axis=1)
        cnt = np.bincount(bmu, minlength=K).astype(float)
        sx = np.bincount(bmu, weights=x0, minlength=K)
        sy = np.bincount(bmu, weights=x1, minlength=K)
        h = _neighbourhood(K, float(sigma))
        den = h @ cnt
        ok = den > 1e-12
        W[ok, 0] = (h @ sx)[ok] / den[ok]
        W[ok, 1] = (h @ sy)[ok] / den[ok]
        if pin:
            W[fixed] = W0[fixed]
    return W


def mst_init(X: np.ndarray, k: int) -> np.ndarray:
    """(k, 2) chain: the MST backbone (diameter path) of about 1.5 k pixels, resampled to k
    nodes."""
    Y = X[:: max(1, len(X) // (3 * k // 2))] if len(X) > 3 * k // 2 else X
    Y = Y[ordering.order_points(Y, insert=False)]  # the backbone spans the rod end to end
    return ordering.resample(Y, k)


def line_init(X: np.ndarray, k: int) -> np.ndarray:
    """(k, 2) nodes evenly along the principal axis of X, spanning its extent."""
    mu = X.mean(axis=0)
    _, _, vt = np.linalg.svd(X - mu, full_matrices=False)
    a = vt[0]
    t = (X - mu) @ a
    return mu + np.linspace(t.min(), t.max(), k)[:, None] * a[None, :]


class SOMExtractor(BaseExtractor):
    """1-D SOM centerline extractor; see the module docstring."""

    Config = SOMConfig
    smooth_chain = False  # the chain is smooth already

    def __init__(self, cfg: Any = None, **params: Any) -> None:
        super().__init__(cfg, **params)
        self.weights_: np.ndarray | None = None

    def reset(self) -> None:
        super().reset()
        self.weights_ = None

    def _sigmas(self, n: int, warm: bool) -> np.ndarray:
        c = self.cfg
        s0 = min(c.sigma_start, 2.0 * c.sigma_end) if warm else c.sigma_start
        if n == 1:
            return np.array([c.sigma_end])
        return s0 * (c.sigma_end / s0) ** (np.arange(n) / (n - 1))

    @property
    def uses_route(self) -> bool:
        return self.cfg.init in ("route", "auto")

    def _curve(self, X: np.ndarray, prep: Any, info: dict, frac: float = 1.0,
               rt: Any = None) -> np.ndarray:
        c = self.cfg
        k = int(round((c.n_nodes or c.n_points) * frac))
        k = max(3, min(k, len(X)))
        whole = frac >= 1.0  # warm start only when the rod is one piece
        warm = bool(c.tracking and whole and self.weights_ is not None
                    and len(self.weights_) == k)
        on_route = False
        fixed = None
        if warm:
            W0 = self.weights_
        elif c.init == "line":
            W0 = line_init(X, k)
        else:
            loops = 0
            if c.init == "auto":
                loops = mask_loops(prep.mask, c.min_loop_px)
                if whole and prep.mask is not None:
                    info["loops_found"] = int(loops)  # the pipeline reuses it
            on_route = rt is not None and (c.init == "route" or loops > 0)
            start = rt.points if on_route else mst_init(X, k)
            if c.n_nodes == 0 and c.node_spacing_px > 0:
                # a long rod gets more nodes, so chords stay on the rod
                k_len = int(round(ordering.arc_length(start)[-1] / c.node_spacing_px * frac))
                k = max(k, k_len)
            if len(X) < c.pixels_per_node * k and rt is not None:
                # at least 12 pixels per node: fewer leave nodes off the rod's middle
                X = subsample(rt.pixels, max(c.max_pixels, c.pixels_per_node * k))
            W0 = ordering.resample(start, k)
            if on_route:
                fixed = route_labels(rt, k) != SKELETON
        info["skeleton_init"] = on_route
        info["n_nodes"] = int(k)
        info["warm_start"] = warm  # started from the previous frame's map
        warm = warm or on_route  # a route start is close: the short (tracking) schedule
        if c.backend == "numpy":
            n_it = c.tracking_iterations if warm else c.iterations
            guess = None
            if on_route and k > c.guess_min_nodes:
                guess = route_node_guess(rt.points, X, k, max(1, int(rt.width)))
            W = batch_som(X, W0, self._sigmas(n_it, warm), fixed,
                          c.search_window if on_route else 0, guess)
        else:
            W = self._minisom(X, W0, warm)
        reordered = False
        if not on_route and ordering.chain_is_folded(W):
            alt = W[ordering.order_points(W)]
            if ordering.arc_length(alt)[-1] < 0.9 * ordering.arc_length(W)[-1]:
                W, reordered = alt, True
        info["reordered"] = reordered
        self.weights_ = W.copy() if whole else None
        return W

    def _minisom(self, X: np.ndarray, W0: np.ndarray, warm: bool) -> np.ndarray:
        from minisom import MiniSom

        c = self.cfg
        k = len(W0)
        sigma = min(c.sigma_start, 2.0 * c.sigma_end) if warm else c.sigma_start
        som = MiniSom(1, k, 2, sigma=sigma, learning_rate=c.learning_rate,
                      neighborhood_function="gaussian", random_seed=c.seed)
        som._weights[0] = W0  # noqa: SLF001 - minisom exposes no setter for an initial map
        n_it = max(1, c.minisom_iterations // (4 if warm else 1))
        som.train_batch(X, n_it)
        return np.asarray(som.get_weights()[0], dtype=float)
