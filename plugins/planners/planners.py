"""The global layer above the local servo: planners (kind ``planner``).

The paper's servo is local: from the start pose it follows the feature error downhill, and
it fails where ||s(r) - s*|| has a local minimum between the start and the target, where a
limit is in the way, or where its path ends on another equilibrium branch of the rod. A
planner uses the *library*, the shapes the features were fitted on, each with the gripper
pose that produced it (:class:`~rodexp.interfaces.ShapeLibrary`), to estimate the pose that
makes the target shape (an inverse model) and a path to it; the loop follows the path by
waypoints, estimates J_0 where it ends, and the local servo finishes (``rodexp.loop.servo``).
A planner sees the target shape (c*, s*) and the current observation, never the true
target pose.

* ``none``: no plan; the paper's local-only servo.
* ``nearest``: the pose of the library shape nearest to s* in feature space, reached in a
  straight line (the issue's probe: 29 of 30 dual-arm targets with PCA p = 6).
* ``inverse``: a learned inverse model (ridge regression from the centerline to the pose,
  see ``inverse.py``), reached in a straight line.
* ``roadmap``: the same estimate, reached through a graph over the library poses: an edge
  joins two recorded poses that are close (``radius_steps``) and whose shapes are as close
  as the recorded motion says continuous shapes are (a branch change or a snap-through makes
  the shape jump), so the path stays on the branches seen in the data; it then goes
  straight from the last node to the estimate.

Why a straight line is the default path: the targets of ``deform`` (Sec. 5.3, and so in
simulation) are made by moving from the start pose to a pose and back, so a straight line
from the start to (an estimate of) that pose is the path the target was made on; the
roadmap is for libraries and starts where that does not hold (a robot that starts from
where the last target left it, a library recorded by another motion).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rodexp.interfaces import Plugin, ShapeLibrary

from .inverse import RidgeInverse, nearest_index

__all__ = ["NoPlanner", "NearestPlanner", "InversePlanner", "RoadmapPlanner"]

INPUTS = ("centerline", "features")


class _LibraryPlanner(Plugin):
    """Shared by the planners that use a library: ``fit`` keeps it, ``plan`` checks it."""

    def fit(self, library: ShapeLibrary) -> _LibraryPlanner:
        if len(library) < 2:
            raise ValueError(
                f"planner {self.plugin_name or type(self).__name__!r} needs a library of at "
                f"least 2 shapes with their poses, got {len(library)}"
            )
        self.library_ = library
        self.r_low_ = library.R.min(axis=0)
        self.r_high_ = library.R.max(axis=0)
        self._fit(library)
        return self

    def _fit(self, library: ShapeLibrary) -> None:
        pass

    def _check(self) -> ShapeLibrary:
        lib = getattr(self, "library_", None)
        if lib is None:
            raise RuntimeError(f"{type(self).__name__}: call fit(library) before plan()")
        return lib

    def _inside(self, r: np.ndarray) -> np.ndarray:
        """An estimate kept within the per-DOF range of the recorded (feasible) poses."""
        return np.clip(r, self.r_low_, self.r_high_)


class NoPlanner(Plugin):
    """``none``: no plan, the paper's local-only servo."""

    @dataclass
    class Config:
        pass

    def fit(self, library: ShapeLibrary | None = None) -> NoPlanner:
        return self

    def plan(self, s_star, c_star, r, s, c) -> np.ndarray:
        return np.zeros((0, np.asarray(r).size))


@dataclass
class NearestConfig:
    """metric: ``features`` (distance in feature space, as the features see shapes) or
    ``centerline`` (RMS point distance)."""

    metric: str = "features"

    def validate(self) -> None:
        if self.metric not in INPUTS:
            raise ValueError(f"metric {self.metric!r} not in {INPUTS}")


class NearestPlanner(_LibraryPlanner):
    """``nearest``: straight to the pose of the library shape nearest to the target."""

    Config = NearestConfig

    def estimate(self, s_star: np.ndarray, c_star: np.ndarray) -> np.ndarray:
        lib = self._check()
        if self.cfg.metric == "features":
            i = nearest_index(lib.S, np.asarray(s_star, float).reshape(-1))[0]
        else:
            i = nearest_index(lib.C.reshape(len(lib), -1),
                              np.asarray(c_star, float).reshape(-1))[0]
        return lib.R[i].copy()

    def plan(self, s_star, c_star, r, s, c) -> np.ndarray:
        return self.estimate(s_star, c_star)[None, :]


@dataclass
class InverseConfig:
    """input: what the inverse model reads, ``centerline`` (default; linear in it, see
    ``inverse.py``) or ``features``; alphas: ridge penalties tried (chosen on a held-out
    ``holdout`` fraction of the library, ``seed``); knn: add the mean residual of this many
    nearest library shapes (0: off)."""

    input: str = "centerline"
    alphas: list[float] = field(default_factory=lambda: [1e-8, 1e-6, 1e-4, 1e-2, 1.0])
    holdout: float = 0.1
    seed: int = 0
    knn: int = 0

    def validate(self) -> None:
        if self.input not in INPUTS:
            raise ValueError(f"input {self.input!r} not in {INPUTS}")
        if not self.alphas or any(a < 0 for a in self.alphas):
            raise ValueError(f"alphas must be a non-empty list of values >= 0, got {self.alphas}")
        if not 0 <= self.holdout < 1:
            raise ValueError(f"holdout must be in [0, 1), got {self.holdout}")
        if self.knn < 0:
            raise ValueError(f"knn must be >= 0, got {self.knn}")


class InversePlanner(_LibraryPlanner):
    """``inverse``: straight to the pose a learned inverse model gives for the target."""

    Config = InverseConfig

    def _fit(self, library: ShapeLibrary) -> None:
        cfg = self.cfg
        X = library.C.reshape(len(library), -1) if cfg.input == "centerline" else library.S
        self.model_ = RidgeInverse(cfg.alphas, cfg.holdout, cfg.seed, cfg.knn).fit(
            X, library.R, library.dof_scale)

    def estimate(self, s_star: np.ndarray, c_star: np.ndarray) -> np.ndarray:
        self._check()
        x = np.asarray(c_star if self.cfg.input == "centerline" else s_star, float).reshape(-1)
        return self._inside(self.model_.predict(x))

    def plan(self, s_star, c_star, r, s, c) -> np.ndarray:
        return self.estimate(s_star, c_star)[None, :]


@dataclass
class RoadmapConfig(InverseConfig):
    """``estimate``: the target pose from the ``inverse`` model (its settings as for the
    ``inverse`` planner) or from the ``nearest`` library shape in feature space; the graph's
    settings: ``neighbours`` per
    node within ``radius_steps`` (pose distance in maximal steps, Euclidean over DOFs);
    an edge is kept when the shapes at its ends differ by at most ``shape_slack`` times
    the shape change per step seen along the recorded motion (its 95th percentile) times
    the edge's length; ``goal_candidates``: how many library poses nearest to the estimate
    are candidates for the last node (the one whose shape is nearest to the target's wins);
    ``max_detour``: a graph path longer than this times the straight distance is not worth
    its steps: the plan is then the straight line. The waypoints are the graph path pulled
    tight: a node is skipped while every node it skips lies within ``radius_steps`` of the
    straight segment that replaces them.

    Measured (dual_arm, a 3000-shape random-motion library): with radius 4 steps the graph
    is little more than the recorded chain and its paths are 10 to 40 times as long as the
    straight line; with radius 30 and 30 neighbours they are 1.0 to 2.7 times as long."""

    estimate: str = "inverse"
    neighbours: int = 30
    radius_steps: float = 30.0
    shape_slack: float = 2.0
    goal_candidates: int = 20
    max_detour: float = 2.0

    def validate(self) -> None:
        super().validate()
        if self.neighbours < 1 or self.radius_steps <= 0 or self.shape_slack <= 0:
            raise ValueError("neighbours must be >= 1, radius_steps and shape_slack > 0")
        if self.goal_candidates < 1:
            raise ValueError(f"goal_candidates must be >= 1, got {self.goal_candidates}")
        if self.max_detour < 1:
            raise ValueError(f"max_detour must be >= 1, got {self.max_detour}")
        if self.estimate not in ("inverse", "nearest"):
            raise ValueError(f"estimate {self.estimate!r} not in ('inverse', 'nearest')")


class RoadmapPlanner(InversePlanner):
    """``roadmap``: to the inverse model's estimate through a graph over the library poses
    (see the module docstring)."""

    Config = RoadmapConfig

    def _fit(self, library: ShapeLibrary) -> None:
        from scipy.sparse import coo_matrix
        from scipy.spatial import cKDTree

        super()._fit(library)
        cfg = self.cfg
        Z = library.R / library.dof_scale
        C = library.C.reshape(len(library), -1)
        n_pts = C.shape[1] // 2
        same = library.segment[1:] == library.segment[:-1]
        i0 = np.flatnonzero(same)
        d_pose = np.linalg.norm(Z[i0 + 1] - Z[i0], axis=1)
        d_shape = np.linalg.norm(C[i0 + 1] - C[i0], axis=1) / np.sqrt(n_pts)
        moving = d_pose > 1e-9
        rate = d_shape[moving] / d_pose[moving]
        self.kappa_ = float(cfg.shape_slack * np.quantile(rate, 0.95)) if rate.size else np.inf
        self.tree_ = cKDTree(Z)
        dist, nb = self.tree_.query(Z, k=min(cfg.neighbours + 1, len(Z)),
                                    distance_upper_bound=cfg.radius_steps)
        # recorded transitions join too, unless the shape jumped (a snap-through on record)
        ok = d_shape <= self.kappa_ * d_pose + 1e-12
        i0, d_pose = i0[ok], d_pose[ok]
        rows, cols, w = [i0, i0 + 1], [i0 + 1, i0], [d_pose, d_pose]
        for j in range(1, nb.shape[1]):
            ok = np.isfinite(dist[:, j])
            a, b = np.flatnonzero(ok), nb[ok, j]
            ds = np.linalg.norm(C[a] - C[b], axis=1) / np.sqrt(n_pts)
            keep = ds <= self.kappa_ * dist[ok, j] + 1e-12
            rows += [a[keep], b[keep]]
            cols += [b[keep], a[keep]]
            w += [dist[ok, j][keep], dist[ok, j][keep]]
        rows, cols, w = (np.concatenate(x) for x in (rows, cols, w))
        w = np.maximum(w, 1e-9)  # zero-length edges (a pause) still join
        self.graph_ = coo_matrix((w, (rows, cols)), shape=(len(Z), len(Z))).tocsr()
        self.n_edges_ = int(self.graph_.nnz // 2)

    def _node_near(self, r: np.ndarray, c: np.ndarray, k: int) -> int | None:
        """The library node nearest to pose r whose shape is consistent with c."""
        lib = self.library_
        z = r / lib.dof_scale
        dist, idx = self.tree_.query(z, k=min(k, len(lib)))
        dist, idx = np.atleast_1d(dist), np.atleast_1d(idx)
        C = lib.C.reshape(len(lib), -1)
        n_pts = C.shape[1] // 2
        ds = np.linalg.norm(C[idx] - c.reshape(-1), axis=1) / np.sqrt(n_pts)
        ok = ds <= self.kappa_ * dist + self.kappa_
        return int(idx[ok][np.argmin(ds[ok])]) if ok.any() else None

    def plan(self, s_star, c_star, r, s, c) -> np.ndarray:
        from scipy.sparse.csgraph import dijkstra

        lib = self._check()
        if self.cfg.estimate == "nearest":
            goal_r = lib.R[nearest_index(lib.S, np.asarray(s_star, float).reshape(-1))[0]]
        else:
            goal_r = self.estimate(s_star, c_star)
        start = self._node_near(np.asarray(r, float), np.asarray(c, float), 10)
        # the last node: of the library poses nearest to the estimate, the one whose shape
        # is nearest to the target's in feature space (the target's branch)
        _, cand = self.tree_.query(goal_r / lib.dof_scale,
                                   k=min(self.cfg.goal_candidates, len(lib)))
        cand = np.atleast_1d(cand)
        goal = int(cand[np.argmin(np.linalg.norm(lib.S[cand] - s_star, axis=1))])
        if start is None:
            return goal_r[None, :]
        dist, pred = dijkstra(self.graph_, indices=start, return_predecessors=True)
        if not np.isfinite(dist[goal]):
            return goal_r[None, :]
        path = [goal]
        while path[-1] != start:
            path.append(int(pred[path[-1]]))
        path.reverse()
        Z = lib.R[path] / lib.dof_scale
        keep = _pull_string(Z, self.cfg.radius_steps)
        waypoints = np.vstack([lib.R[[path[i] for i in keep]], goal_r[None, :]])
        legs = np.diff(np.vstack([np.asarray(r, float)[None, :], waypoints]), axis=0)
        length = float(np.sum(np.max(np.abs(legs) / lib.dof_scale, axis=1)))
        straight = float(np.max(np.abs(goal_r - r) / lib.dof_scale))
        if length > self.cfg.max_detour * max(straight, 1.0):
            return goal_r[None, :]
        return waypoints


def _pull_string(Z: np.ndarray, radius: float) -> list[int]:
    """Indices of the path Z (m, q) to keep as waypoints: from each kept node, the farthest
    later node such that every node in between lies within ``radius`` of the straight
    segment joining them (the motion stays within that tube around the recorded path)."""
    keep = [0]
    i, m = 0, len(Z)
    while i < m - 1:
        j = i + 1
        for cand in range(m - 1, i + 1, -1):
            a, b = Z[i], Z[cand]
            ab = b - a
            L2 = float(ab @ ab)
            mid = Z[i + 1:cand]
            if L2 == 0.0:
                off = np.linalg.norm(mid - a, axis=1)
            else:
                t = np.clip((mid - a) @ ab / L2, 0.0, 1.0)
                off = np.linalg.norm(mid - (a + t[:, None] * ab), axis=1)
            if off.size == 0 or float(off.max()) <= radius:
                j = cand
                break
        keep.append(j)
        i = j
    return keep
