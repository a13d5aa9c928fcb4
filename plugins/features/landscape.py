"""The landscape of the feature error: do the features lead a local servo to its target?

Reconstruction error says how well ``decode(encode(c))`` reproduces c. The local servo
(``planner=none``) needs something else: it descends the feature error
e(r) = ||s(r) - s*|| (s(r) = f(c(r)), f the features' encoder) with a Gauss-Newton-like step
(the MPC's u = (a J^T J + Q)^{-1} b J^T e, J = ds/dr) and stops wherever that step vanishes,
target reached or not (the ``stalled`` reason of :mod:`rodexp.diagnosis`). This module
measures that landscape without a servo run, on the rod's shapes and the features alone.

Paths. A pair is a start pose r0 and a target pose r*, drawn as ``deform`` draws its targets
(:func:`draw_pairs`: r0 the backend's start pose, r* from ``backend.sample_r`` such that the
shape differs from the start by at least ``min_change_rel`` x L RMS per point). The rod is
moved quasi-statically along the straight line from r0 to r* (the motion that makes a
target in ``deform``, so the path ends exactly at c*), and the centerline is recorded at
K + 1 equally spaced poses r_k = r0 + (k / K)(r* - r0), no two more than one servo step
(``max_step`` (q,)) apart: c_0 .. c_K, c_K = c*. Where the backend can solve a static shape
for given end poses (the simulator's ``equilibrium``), the shape Jacobian is recorded too,
G_k = dc/dr at r_k (2N, q), by central differences of +-``JAC_STEP`` x one servo step per DOF,
in shape units per servo step. The paths depend on the backend only, so one set of paths
scores any number of features (:func:`landscape_metrics`; cached by :func:`cached_paths`).

Scores of the features f on the paths, with e_k = ||f(c_k) - f(c*)|| and, the same in shape
space, d_k = ||c_k - c*|| (T3):

* ``steerable`` (the headline): the fraction of pairs where the features steer the rod
  towards its target all along the path: (1) the feature error never rises
  (``monotone``); (2) at every pose of the path the features' Gauss-Newton step,
  u_k = J_k^+ (s* - s_k) with J_k = (df/dc) G_k, does not move the shape away from c*:
  cos(G_k u_k, c* - c_k) >= ``steer_cos`` (0); (3) the features see every direction in
  which the grippers change the shape: visibility >= ``VISIBLE`` (below). A pair fails
  where a ridge stands between start and target, where the features' step points the
  rod elsewhere (they fold, or weigh the shape's directions very unevenly), or where a
  motion changes the shape but not the features (p < q, or a flat spot of the encoder):
  where a local servo stalls or converges in feature space to another shape.
* ``gn_cos``: the mean over pairs of min_k cos(G_k u_k, c* - c_k).
* ``visibility``: the mean over pairs of min_k sqrt(lambda_min / lambda_max) of the pencil
  (J_k^T J_k, G_k^T G_k): 1 when the features see all directions of shape change alike (a
  scaled isometry of shape space: distances preserved up to scale), 0 when some motion
  changes the shape but not the features.
* ``monotone``: the fraction of pairs whose feature error never rises along the path,
  e_{k+1} <= e_k + ``rise_tol`` x e_0 for every k (a rise is a ridge between r0 and r*).
* ``monotone_c``: the same for d, the shape space itself (what ideal, distance-preserving
  features would give; a property of the backend and the pairs, not of f).
* ``rise``: the mean over pairs of the largest rise max_k (e_k - min_{j<k} e_j) / e_0: how
  high the worst ridge on the path is, relative to the starting error (0 for a monotone path).
* ``rank_corr``: the mean over pairs of the Spearman correlation of e and d along the path:
  whether f orders the path's shapes by their distance to the target as the shapes do.

What is not modelled: the servo's own path (it leaves the straight line where J changes
along it), its estimated J (Broyden updates from J_0), the MPC's weights, limits and
saturation. ``steerable`` is measured where a servo with the true Jacobian would go if it
went straight. How well it predicts the servo's success on the Table 2 presets is stated in
docs/features.md (measured per target and per configuration).

Shapes: paths are lists of (K_i + 1, N, 2) arrays in the backend's units (metres in the
simulator), G lists of (K_i + 1, 2N, q) arrays (shape units per servo step); ``max_step``
(q,) in metres / radians per DOF, as the servo's per-step limits.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rodexp.interfaces import SimulatorTruth, angular_mask

#: a rise on a path smaller than this fraction of the starting feature error is numerical
#: noise (float32 weights, the rod solver's tolerance), not a ridge
RISE_TOL = 1e-3
#: the features' Gauss-Newton step steers towards the target shape when the shape change it
#: makes does not point away from c* (cos >= 0); of 0, 0.25 and 0.5 the best predictor of
#: the servo's success per target on the Table 2 presets (docs/features.md)
STEER_COS = 0.0
#: a direction of shape change counts as invisible to the features when they see it less
#: than 1/1000 of the best-seen one (visibility below this): p < q gives ~1e-8
VISIBLE = 1e-3
#: finite differences for G = dc/dr and for the features' Jacobian: +- this fraction of one
#: servo step per DOF (1 mm, 0.01 rad at the default limits): small against the rod's
#: curvature of the shape map, large against the solver's tolerance
JAC_STEP = 0.1


@dataclass
class LandscapeConfig:
    """How the landscape is sampled: ``n_pairs`` (start, target) pairs from ``seed``, targets
    differing from the start by >= ``min_change_rel`` x L RMS per point, path points at most
    one step (``max_linear_step_m``, ``max_angular_step_rad``) apart, at least ``min_points``
    per path; ``rise_tol``: see :data:`RISE_TOL`."""

    n_pairs: int = 100
    seed: int = 2021
    min_change_rel: float = 0.03
    max_linear_step_m: float = 0.01
    max_angular_step_rad: float = 0.1
    min_points: int = 10
    rise_tol: float = RISE_TOL
    steer_cos: float = STEER_COS

    def validate(self) -> None:
        if self.n_pairs < 1:
            raise ValueError(f"landscape.n_pairs must be >= 1, got {self.n_pairs}")
        if self.min_points < 2:
            raise ValueError(f"landscape.min_points must be >= 2, got {self.min_points}")
        if self.max_linear_step_m <= 0 or self.max_angular_step_rad <= 0:
            raise ValueError("landscape step limits must be > 0")
        if not 0 <= self.rise_tol < 1:
            raise ValueError(f"landscape.rise_tol must be in [0, 1), got {self.rise_tol}")
        if not -1 <= self.steer_cos <= 1:
            raise ValueError(f"landscape.steer_cos must be in [-1, 1], got {self.steer_cos}")


@dataclass
class Paths:
    """Straight-line paths in r: ``r0`` (P, q) and ``r_star`` (P, q) per pair, ``C`` a list
    of P arrays (K_i + 1, N, 2), the centerlines from the start to the target, and ``G`` a
    list of P arrays (K_i + 1, 2N, q), the shape Jacobians dc/dr per servo step at those
    poses (empty where the backend cannot solve static shapes)."""

    r0: np.ndarray
    r_star: np.ndarray
    C: list[np.ndarray] = field(default_factory=list)
    G: list[np.ndarray] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.C)


def step_limits(backend: Any, max_linear_step_m: float, max_angular_step_rad: float) -> np.ndarray:
    """(q,) per-DOF step limits of ``backend`` (angular DOFs in radians)."""
    is_ang = angular_mask(backend)
    return np.where(is_ang, max_angular_step_rad, max_linear_step_m)


def draw_pairs(backend: Any, cfg: LandscapeConfig, attempts: int = 50) -> np.ndarray:
    """``n_pairs`` target poses r* (P, q) from the start pose, as ``deform`` draws targets:
    pair i uses ``np.random.default_rng([seed, i])`` and ``backend.sample_r``, and keeps the
    first pose whose shape (reached by moving there from the start) differs from the start
    shape by at least ``min_change_rel`` x L RMS per point. Same seed, same targets as a
    ``deform`` run with ``task.target_seed`` = seed."""
    L = float(backend.rod_length_m)
    out = []
    for i in range(cfg.n_pairs):
        obs0 = backend.reset()
        c0 = np.asarray(obs0.centerline, float)
        r0 = np.asarray(obs0.r, float)
        rng = np.random.default_rng([cfg.seed, i])
        for _ in range(attempts):
            r_star = np.asarray(backend.sample_r(rng), float)
            obs = backend.move_to(r_star)
            c = np.asarray(obs.centerline, float)
            r_reached = np.asarray(obs.r, float)
            backend.move_to(r0)
            if _rms(c, c0) >= cfg.min_change_rel * L:
                out.append(r_reached)
                break
        else:
            raise RuntimeError(
                f"landscape: no target differing from the start by >= {cfg.min_change_rel} L "
                f"RMS per point in {attempts} attempts (pair {i}): lower min_change_rel"
            )
    return np.array(out)


def straight_paths(backend: Any, r_star: np.ndarray, max_step: np.ndarray,
                   min_points: int = 10, jacobians: bool = True) -> Paths:
    """Move from the start pose to each target pose of ``r_star`` (P, q) in a straight line
    and record the centerline at K + 1 equally spaced poses, K = max(min_points - 1,
    ceil(max_i |r*_i - r0_i| / max_step_i)), and (``jacobians``, where the backend has
    ``equilibrium`` and ``ends_from_r``) the shape Jacobian there (:func:`shape_jacobian`).
    The backend must observe centerlines (the simulator's direct path)."""
    r_star = np.atleast_2d(np.asarray(r_star, float))
    max_step = np.asarray(max_step, float)
    jacobians = jacobians and isinstance(backend, SimulatorTruth)
    r0s, paths, jacs = [], [], []
    for r_t in r_star:
        obs = backend.reset()
        r0 = np.asarray(obs.r, float)
        if obs.centerline is None:
            raise ValueError(
                "landscape: the backend gives no centerline (camera-only backends cannot "
                "be measured; use the simulator with backend.observation=centerline)"
            )
        K = max(min_points - 1, int(np.ceil(np.max(np.abs(r_t - r0) / max_step))))
        C, G = [], []
        for k in range(K + 1):
            r_k = r0 + (k / K) * (r_t - r0)
            if k:
                obs = backend.move_to(r_k)
            C.append(np.asarray(obs.centerline, float))
            if jacobians:
                G.append(shape_jacobian(backend, np.asarray(obs.r, float), max_step))
        r0s.append(r0)
        paths.append(np.array(C))
        if jacobians:
            jacs.append(np.array(G, dtype=np.float32))
    return Paths(np.array(r0s), r_star, paths, jacs)


def shape_jacobian(backend: Any, r: np.ndarray, max_step: np.ndarray) -> np.ndarray:
    """G = dc/dr (2N, q) at pose ``r`` in shape units per servo step: column j is
    (c(r + h e_j) - c(r - h e_j)) / (2 JAC_STEP), h = JAC_STEP x max_step_j, from the
    backend's static solutions (warm-started on the current branch; the state is kept)."""
    cols = []
    for j in range(len(r)):
        d = np.zeros(len(r))
        d[j] = JAC_STEP * max_step[j]
        c_plus = backend.equilibrium(backend.ends_from_r(r + d))
        c_minus = backend.equilibrium(backend.ends_from_r(r - d))
        cols.append((np.asarray(c_plus) - np.asarray(c_minus)).ravel() / (2 * JAC_STEP))
    return np.array(cols).T


def make_paths(backend: Any, cfg: LandscapeConfig) -> Paths:
    """The pairs of ``cfg`` on ``backend`` (:func:`draw_pairs`) and their straight paths
    (:func:`straight_paths`), points at most one step of ``cfg`` apart."""
    cfg.validate()
    r_star = draw_pairs(backend, cfg)
    limits = step_limits(backend, cfg.max_linear_step_m, cfg.max_angular_step_rad)
    return straight_paths(backend, r_star, limits, cfg.min_points)


#: bump when the way paths are made changes (old cache entries are then not used)
PATHS_VERSION = 2


def paths_key(backend_cfg: dict, cfg: LandscapeConfig) -> str:
    """Cache key of the paths: a hash of the backend config and the sampling settings
    (not ``rise_tol`` and ``steer_cos``, which only score them)."""
    payload = {"version": PATHS_VERSION, "backend": backend_cfg,
               **{k: v for k, v in asdict(cfg).items() if k not in ("rise_tol", "steer_cos")}}
    text = json.dumps(payload, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def save_paths(path: str | Path, paths: Paths) -> Path:
    """Write ``paths`` to one ``.npz`` (no pickle), atomically (a temporary file renamed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lengths = np.array([len(c) for c in paths.C], dtype=np.int64)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    extra = {"G": np.concatenate(paths.G)} if paths.G else {}
    np.savez(tmp, r0=paths.r0, r_star=paths.r_star, lengths=lengths,
             C=np.concatenate(paths.C) if paths.C else np.zeros((0, 0, 2)), **extra)
    os.replace(tmp, path)
    return path


def load_paths(path: str | Path) -> Paths:
    """Read a file written by :func:`save_paths`."""
    with np.load(path, allow_pickle=False) as z:
        C, lengths = z["C"], z["lengths"]
        r0, r_star = z["r0"], z["r_star"]
        G = z["G"] if "G" in z.files else None
    if (int(lengths.sum()) != len(C) or len(lengths) != len(r0) or len(r0) != len(r_star)
            or (G is not None and len(G) != len(C))):
        raise ValueError(f"{path}: inconsistent landscape paths file (delete it to remake it)")
    bounds = np.concatenate([[0], np.cumsum(lengths)])
    cut = list(zip(bounds[:-1], bounds[1:], strict=True))
    return Paths(r0, r_star, [C[a:b] for a, b in cut],
                 [] if G is None else [G[a:b] for a, b in cut])


def cached_paths(cache_dir: str | Path, backend_cfg: dict, cfg: LandscapeConfig,
                 make_backend: Any) -> tuple[Paths, bool]:
    """The paths of ``cfg`` on the backend described by ``backend_cfg`` (a plain dict), from
    ``<cache_dir>/landscape/<paths_key>.npz`` or made now on ``make_backend()`` (closed
    afterwards) and cached. Returns ``(paths, made now)``."""
    path = Path(cache_dir) / "landscape" / f"{paths_key(backend_cfg, cfg)}.npz"
    if path.is_file():
        try:
            return load_paths(path), False
        except (OSError, ValueError, KeyError):
            pass  # a damaged entry is made again
    backend = make_backend()
    try:
        paths = make_paths(backend, cfg)
    finally:
        backend.close()
    save_paths(path, paths)
    return paths, True


def path_profile(features: Any, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Feature and shape errors to the path's end along one path ``C`` (K + 1, N, 2):
    ``e`` (K + 1,) = ||f(c_k) - f(c_K)|| and ``d`` (K + 1,) = ||c_k - c_K||."""
    X = C.reshape(len(C), -1)
    S = np.asarray(features.encode(X), float)
    e = np.linalg.norm(S - S[-1], axis=1)
    d = np.linalg.norm(X - X[-1], axis=1)
    return e, d


def largest_rise(e: np.ndarray) -> float:
    """max_k (e_k - min_{j<k} e_j) / e_0, clipped at 0: the highest ridge on the way down,
    relative to the starting value (0 for a non-increasing sequence)."""
    e = np.asarray(e, float)
    if e.size < 2 or e[0] <= 0:
        return 0.0
    low = np.minimum.accumulate(e)
    return float(max(np.max(e[1:] - low[:-1]), 0.0) / e[0])


def is_monotone(e: np.ndarray, tol: float = RISE_TOL) -> bool:
    """Whether e never rises by more than ``tol`` x e_0 from one point to the next."""
    e = np.asarray(e, float)
    return bool(e.size < 2 or np.all(np.diff(e) <= tol * e[0]))


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    if a.size < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    ra = np.argsort(np.argsort(a)).astype(float)
    rb = np.argsort(np.argsort(b)).astype(float)
    return float(np.corrcoef(ra, rb)[0, 1])


def path_steering(features: Any, C: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How the features steer along one path, at poses k = 0 .. K - 1 (c* = c_K).

    J_k = (df/dc) G_k (p, q) is the features' Jacobian per servo step (central differences
    of the encoder along the columns of G_k, +-``JAC_STEP`` of a servo step). Returns

    * ``cos`` (K,): cos(G_k u_k, c* - c_k), u_k = J_k^+ (s* - s_k) the features'
      Gauss-Newton step (what a local servo with the true J commands) and G_k u_k the shape
      change it makes;
    * ``vis`` (K,): sqrt(lambda_min / lambda_max) of the pencil (J_k^T J_k, G_k^T G_k): 1
      when the features see every direction of shape change alike (a scaled isometry), 0
      when some motion changes the shape but not the features (always so for p < q).

    ``C`` (K + 1, N, 2), ``G`` (K + 1, 2N, q)."""
    X = C.reshape(len(C), -1)
    K, q = len(X) - 1, G.shape[2]
    S = np.asarray(features.encode(X), float)
    Gd = np.asarray(G[:K], float)
    # all perturbed shapes in one encode: (K, q, 2, 2N) -> (K * q * 2, 2N)
    pert = X[:K, None, None, :] + np.array([JAC_STEP, -JAC_STEP])[None, None, :, None] * \
        np.transpose(Gd, (0, 2, 1))[:, :, None, :]
    Sp = np.asarray(features.encode(pert.reshape(-1, X.shape[1])), float).reshape(K, q, 2, -1)
    cos, vis = np.empty(K), np.empty(K)
    for k in range(K):
        J = ((Sp[k, :, 0] - Sp[k, :, 1]) / (2 * JAC_STEP)).T  # (p, q)
        u = np.linalg.lstsq(J, S[-1] - S[k], rcond=None)[0]
        dc, to_target = Gd[k] @ u, X[-1] - X[k]
        denom = np.linalg.norm(dc) * np.linalg.norm(to_target)
        cos[k] = float(dc @ to_target / denom) if denom > 0 else 0.0
        vis[k] = _visibility(J, Gd[k])
    return cos, vis


def _visibility(J: np.ndarray, G: np.ndarray) -> float:
    """sqrt(lambda_min / lambda_max) of J^T J v = lambda G^T G v (0 if G^T G is singular:
    the rod's shape does not move along some DOF, nothing to see there)."""
    B = G.T @ G
    try:
        L = np.linalg.cholesky(B)
    except np.linalg.LinAlgError:
        return 0.0
    Linv = np.linalg.inv(L)
    w = np.linalg.eigvalsh(Linv @ (J.T @ J) @ Linv.T)
    return float(np.sqrt(max(w[0], 0.0) / w[-1])) if w[-1] > 0 else 0.0


def landscape_metrics(features: Any, paths: Paths, rise_tol: float = RISE_TOL,
                      steer_cos: float = STEER_COS, per_pair: bool = False) -> dict[str, Any]:
    """Scores of ``features`` on ``paths`` (see the module docstring): ``steerable``,
    ``gn_cos``, ``visibility`` (these three NaN without shape Jacobians), ``monotone``,
    ``monotone_c``, ``rise``, ``rank_corr``, ``n_pairs``; with ``per_pair`` also ``pairs``:
    one dict of the same scores per pair (``gn_cos``, ``visibility``: the pair's minimum
    along its path)."""
    rows = []
    with_g = len(paths.G) == len(paths.C)
    for i, C in enumerate(paths.C):
        e, d = path_profile(features, C)
        row = {
            "monotone": is_monotone(e, rise_tol),
            "monotone_c": is_monotone(d, rise_tol),
            "rise": largest_rise(e),
            "rank_corr": _spearman(e, d),
        }
        if with_g:
            cos, vis = path_steering(features, C, paths.G[i])
            row["gn_cos"] = float(np.min(cos))
            row["visibility"] = float(np.min(vis))
            row["steerable"] = bool(row["monotone"] and row["gn_cos"] >= steer_cos
                                    and row["visibility"] >= VISIBLE)
        rows.append(row)
    if not rows:
        raise ValueError("landscape_metrics: no paths")
    corr = np.array([r["rank_corr"] for r in rows], float)
    nan = float("nan")
    out: dict[str, Any] = {
        "steerable": float(np.mean([r["steerable"] for r in rows])) if with_g else nan,
        "gn_cos": float(np.mean([r["gn_cos"] for r in rows])) if with_g else nan,
        "visibility": float(np.mean([r["visibility"] for r in rows])) if with_g else nan,
        "monotone": float(np.mean([r["monotone"] for r in rows])),
        "monotone_c": float(np.mean([r["monotone_c"] for r in rows])),
        "rise": float(np.mean([r["rise"] for r in rows])),
        "rank_corr": float(np.nanmean(corr)) if np.isfinite(corr).any() else nan,
        "n_pairs": float(len(rows)),
    }
    if per_pair:
        out["pairs"] = rows
    return out


def _rms(c: np.ndarray, c_ref: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((np.asarray(c) - np.asarray(c_ref)) ** 2, axis=-1))))


def match_targets(targets: list[dict], pairs: list[dict]) -> list[dict]:
    """Join a deform run's per-target rows (``diagnosis/targets.json``: ``target``,
    ``converged``, ``reason``) with the landscape's per-pair rows of the same targets
    (``landscape/pairs.json``: ``target``, ``monotone``, ``rise``, ...) by target index."""
    by_index = {int(p["target"]): p for p in pairs}
    out = []
    for t in targets:
        p = by_index.get(int(t["target"]))
        if p is not None:
            out.append({"target": int(t["target"]), "converged": bool(t["converged"]),
                        "reason": t.get("reason"),
                        "steerable": bool(p.get("steerable", p["monotone"])),
                        "monotone": bool(p["monotone"]),
                        "gn_cos": float(p.get("gn_cos", float("nan")))})
    return out


def agreement(rows: list[dict], key: str = "steerable") -> dict[str, Any]:
    """How well the per-target prediction ``key`` (``steerable`` or ``monotone``) predicts
    "converged" on rows of :func:`match_targets`: ``n``, ``n_predicted`` (targets predicted
    to converge), ``success_if_predicted`` / ``success_if_not`` (success rates, NaN for an
    empty group), ``stalled_if_predicted`` / ``stalled_if_not`` (counts), ``accuracy`` (share
    of targets where prediction == converged) and ``base_rate`` (the accuracy of always
    predicting the more common outcome)."""
    yes = [r for r in rows if r[key]]
    no = [r for r in rows if not r[key]]

    def rate(group: list[dict]) -> float:
        return float(np.mean([r["converged"] for r in group])) if group else float("nan")

    n = len(rows)
    conv = sum(r["converged"] for r in rows)
    return {
        "n": n, "n_predicted": len(yes),
        "success_if_predicted": rate(yes), "success_if_not": rate(no),
        "stalled_if_predicted": sum(r["reason"] == "stalled" for r in yes),
        "stalled_if_not": sum(r["reason"] == "stalled" for r in no),
        "accuracy": float(np.mean([bool(r[key]) == r["converged"] for r in rows]))
        if n else float("nan"),
        "base_rate": max(conv, n - conv) / n if n else float("nan"),
    }
