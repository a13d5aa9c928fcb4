"""The ``sim`` backend: a planar elastic rod held by fixed clamps and/or grippers.

Each rod end is either fixed or grasped; a grasped end moves along a chosen subset of its
DOFs ``x``, ``y``, ``theta`` (the rest stay at the start pose). The grasped DOFs, end 0 first,
form ``r`` (q,). Each motion is quasi-static: the rod follows its equilibrium branch through
small increments (``max_step_m``, ``max_step_rad``) and snaps through when a branch ends,
as a real rod would (see ``rod.py``).

Layout presets (``layout``):

* ``paper_sim`` (the paper's simulation, q = 2): end 0 clamped at (0, 0) pointing along +x;
  end 1 held by a planar gripper that moves in x and y with its orientation fixed at 0 rad,
  starting at (0.4, 0.4) m, the centre of the paper's Jacobian-validation circle. With the
  default 0.8 m rod the ends start 0.566 m apart and the rod is a clearly bent S-shape.
  Gripper workspace x in [0.05, 0.8] m, y in [-0.1, 0.75] m.
* ``dual_arm`` (the experiment, q = 6): both ends grasped in x, y, theta. End 0 starts at
  (0, 0) at +0.5 rad, end 1 at (0.6, 0) at -0.5 rad: an arch. Workspace x in [-0.3, 0.9] m,
  y in [-0.5, 0.6] m; gripper angles within 1.2 rad of their start.
* ``custom``: set ``end0_dofs`` / ``end1_dofs`` (lists drawn from "x", "y", "theta"; empty =
  fixed) and the start poses yourself. Any field that is set overrides the preset.

Angles are not wrapped: ``theta`` is the tangent angle of the rod at the end, pointing from
end 0 towards end 1, and a gripper that turns by 2 pi twists the rod by a full turn.
Gravity (``gravity_mps2`` > 0) acts along -y.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rodexp.interfaces import (
    DistanceLimit,
    InfeasibleCommandError,
    Observation,
    Plugin,
    SolverError,
    StepConstraints,
)
from rodexp.limits import clamp_on_segment

from .camera import Camera, CameraConfig
from .rod import RodModel, RodSolution, stiffness_profile

__all__ = ["SimBackend", "LAYOUTS"]

DOF_KEYS = ("x", "y", "theta")
SNAP_RAD = 0.2  # a fallback solve that turns some segment by more than this is a snap-through

LAYOUTS: dict[str, dict[str, Any]] = {
    "paper_sim": {
        "end0_dofs": [],
        "end1_dofs": ["x", "y"],
        "end0_start": [0.0, 0.0, 0.0],
        "end1_start": [0.4, 0.4, 0.0],
        "workspace_m": [0.05, 0.8, -0.1, 0.75],
        "theta_range_rad": 1.2,
    },
    "dual_arm": {
        "end0_dofs": ["x", "y", "theta"],
        "end1_dofs": ["x", "y", "theta"],
        "end0_start": [0.0, 0.0, 0.5],
        "end1_start": [0.6, 0.0, -0.5],
        "workspace_m": [-0.3, 0.9, -0.5, 0.6],
        "theta_range_rad": 1.2,
    },
    "custom": {
        "end0_dofs": [],
        "end1_dofs": ["x", "y", "theta"],
        "end0_start": [0.0, 0.0, 0.0],
        "end1_start": [0.5, 0.2, 0.0],
        "workspace_m": [-1.0, 1.0, -1.0, 1.0],
        "theta_range_rad": 1.2,
    },
}


@dataclass
class SimBackendConfig:
    """Parameters of the simulated rod and its grippers (SI units)."""

    length_m: float = 0.8
    n_points: int = 100
    # bending stiffness EI (N m^2), mean over the rod; without gravity only its profile
    # changes the shape, with gravity the ratio rho g L^3 / EI matters
    stiffness: float = 1.0
    stiffness_profile: str = "uniform"  # uniform | linear | exponential
    stiffness_end_ratio: float = 1.0  # EI(end 1) / EI(end 0) for non-uniform profiles
    # any profile: relative EI at equidistant stations from end 0 to end 1 (>= 2 values,
    # interpolated linearly onto the points, normalised to mean 1); overrides the above
    stiffness_values: list[float] | None = None
    linear_density_kgpm: float = 0.05
    gravity_mps2: float = 0.0  # along -y; 0 = planar table, 9.81 = vertical plane
    layout: str = "paper_sim"  # paper_sim | dual_arm | custom
    # overrides of the layout preset (None = preset value)
    end0_dofs: list[str] | None = None
    end1_dofs: list[str] | None = None
    end0_start: list[float] | None = None  # (x m, y m, theta rad)
    end1_start: list[float] | None = None
    workspace_m: list[float] | None = None  # (xmin, xmax, ymin, ymax) for grasped ends
    theta_range_rad: float | None = None  # grasped angles stay within start +- range
    max_end_distance_ratio: float = 0.99  # ends farther apart than this * L are infeasible
    sample_max_distance_ratio: float = 0.9  # sample_r keeps ends within this * L
    sample_min_distance_ratio: float = 0.1
    max_step_m: float = 0.01  # largest quasi-static increment of a position
    max_step_rad: float = 0.05  # largest quasi-static increment of an angle
    on_infeasible: str = "raise"  # raise | clamp
    # "centerline": the centerline in metres straight from the model (the paper's
    # simulations); "image": also a rendered BGR frame from ``camera`` that the servo loop
    # sends through the centerline extractor (the whole vision pipeline in the loop)
    observation: str = "centerline"
    solver_tol: float = 1e-9
    camera: CameraConfig = field(default_factory=CameraConfig)

    def validate(self) -> None:
        if self.length_m <= 0:
            raise ValueError(f"length_m must be > 0, got {self.length_m}")
        if self.n_points < 4:
            raise ValueError(f"n_points must be >= 4, got {self.n_points}")
        if self.stiffness <= 0:
            raise ValueError(f"stiffness must be > 0, got {self.stiffness}")
        if self.layout not in LAYOUTS:
            raise ValueError(
                f"unknown layout {self.layout!r}; choose one of {', '.join(LAYOUTS)}"
            )
        if self.on_infeasible not in ("raise", "clamp"):
            raise ValueError(
                f"on_infeasible must be 'raise' or 'clamp', got {self.on_infeasible!r}"
            )
        if self.observation not in ("centerline", "image"):
            raise ValueError(
                f"observation must be 'centerline' or 'image', got {self.observation!r}"
            )
        self.camera.validate()
        for name in ("end0_dofs", "end1_dofs"):
            dofs = getattr(self, name)
            if dofs is not None:
                bad = [d for d in dofs if d not in DOF_KEYS]
                if bad or len(set(dofs)) != len(dofs):
                    raise ValueError(f"{name} must be distinct items of {DOF_KEYS}, got {dofs}")
        for name in ("end0_start", "end1_start"):
            v = getattr(self, name)
            if v is not None and len(v) != 3:
                raise ValueError(f"{name} must be (x, y, theta), got {v}")
        if self.workspace_m is not None and len(self.workspace_m) != 4:
            raise ValueError(
                f"workspace_m must be (xmin, xmax, ymin, ymax), got {self.workspace_m}"
            )
        if not 0 < self.max_end_distance_ratio < 1:
            raise ValueError("max_end_distance_ratio must be in (0, 1)")
        if self.max_step_m <= 0 or self.max_step_rad <= 0:
            raise ValueError("max_step_m and max_step_rad must be > 0")
        stiffness_profile(self.stiffness_profile, 4, self.stiffness_end_ratio)
        if self.stiffness_values is not None:
            v = np.asarray(self.stiffness_values, dtype=float)
            if v.size < 2 or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ValueError(
                    f"stiffness_values must be >= 2 positive numbers, got {self.stiffness_values}"
                )


def node_stiffness(c: SimBackendConfig) -> np.ndarray:
    """Relative bending stiffness (mean 1) at the ``c.n_points`` points of the rod."""
    if c.stiffness_values is not None:
        v = np.asarray(c.stiffness_values, dtype=float)
        ei = np.interp(np.linspace(0, 1, c.n_points), np.linspace(0, 1, v.size), v)
        return ei / ei.mean()
    return stiffness_profile(c.stiffness_profile, c.n_points, c.stiffness_end_ratio)


class SimBackend(Plugin):
    """Simulated planar rod (see the module docstring for layouts and conventions).

    ``SimBackend(cfg)`` with a ``SimBackend.Config`` or ``SimBackend(**params)``.
    """

    Config = SimBackendConfig

    def __init__(self, cfg: Any = None, **params: Any) -> None:
        super().__init__(cfg, **params)
        c = self.cfg
        c.validate()
        preset = LAYOUTS[c.layout]

        def pick(name):
            v = getattr(c, name)
            return preset[name] if v is None else v

        self._dofs = (list(pick("end0_dofs")), list(pick("end1_dofs")))
        self._start = np.array([pick("end0_start"), pick("end1_start")], dtype=float)
        self.workspace_m = np.array(pick("workspace_m"), dtype=float)
        self.theta_range_rad = float(pick("theta_range_rad"))
        self._index: list[tuple[int, int]] = []  # (end, component) per DOF
        names = []
        for end in (0, 1):
            for key in DOF_KEYS:
                if key in self._dofs[end]:
                    self._index.append((end, DOF_KEYS.index(key)))
                    names.append(f"{key}{end}")
        self.q: int = len(self._index)
        if self.q == 0:
            raise ValueError("layout has no grasped DOF: nothing to control")
        self.dof_names: list[str] = names
        self.dof_is_angular = np.array([k == 2 for _, k in self._index], dtype=bool)
        self.rod_length_m: float = float(c.length_m)
        self.n_points: int = int(c.n_points)
        self._rows = np.array([e for e, _ in self._index])
        self._cols = np.array([k for _, k in self._index])
        self._step = np.where(self.dof_is_angular, c.max_step_rad, c.max_step_m)
        theta_start = self._start[self._rows, self._cols]
        self.r_low = np.where(
            self.dof_is_angular,
            theta_start - self.theta_range_rad,
            np.where(self._cols == 0, self.workspace_m[0], self.workspace_m[2]),
        )
        self.r_high = np.where(
            self.dof_is_angular,
            theta_start + self.theta_range_rad,
            np.where(self._cols == 0, self.workspace_m[1], self.workspace_m[3]),
        )
        # delta = M u: how a motion u of the grasped DOFs changes p1 - p0 (step_constraints)
        self._distance_map = np.zeros((2, self.q))
        for k, (end, comp) in enumerate(self._index):
            if comp < 2:
                self._distance_map[comp, k] = 1.0 if end == 1 else -1.0
        self._distance_moves = bool(self._distance_map.any())
        self.rod_: RodModel | None = None
        self.ends_: np.ndarray | None = None
        self.sol_: RodSolution | None = None
        self._eq_cache: tuple[np.ndarray, RodSolution] | None = None
        self._start_sol: RodSolution | None = None  # the start pose's equilibrium (reset)
        self.n_solves_ = 0
        self.n_snaps_ = 0

    # ------------------------------------------------------------------ helpers
    def _model(self) -> RodModel:
        if self.rod_ is None:
            c = self.cfg
            ei = c.stiffness * node_stiffness(c)
            self.rod_ = RodModel(
                c.length_m,
                c.n_points,
                stiffness=ei,
                linear_density_kgpm=c.linear_density_kgpm,
                gravity_mps2=c.gravity_mps2,
                tol=c.solver_tol,
            )
        return self.rod_

    def _require_reset(self) -> None:
        if self.ends_ is None:
            raise RuntimeError("SimBackend: call reset() before apply()/move_to()/state()")

    def ends_from_r(self, r, base: np.ndarray | None = None) -> np.ndarray:
        """(2, 3) end poses ((x0, y0, theta0), (x1, y1, theta1)) for grasped DOFs ``r``; the
        non-grasped components come from ``base`` (default: the current or start pose)."""
        if base is None:
            base = self.ends_ if self.ends_ is not None else self._start
        ends = np.array(base, dtype=float, copy=True)
        ends[self._rows, self._cols] = np.asarray(r, dtype=float)
        return ends

    def r_from_ends(self, ends) -> np.ndarray:
        return np.asarray(ends, dtype=float)[self._rows, self._cols].copy()

    @property
    def r(self) -> np.ndarray:
        self._require_reset()
        return self.r_from_ends(self.ends_)

    def end_distance_m(self, ends) -> float:
        e = np.asarray(ends, dtype=float)
        return float(math.hypot(e[1, 0] - e[0, 0], e[1, 1] - e[0, 1]))

    def _violation(self, r) -> str | None:
        """None when grasped DOFs ``r`` are feasible, else a message naming the problem."""
        tol = 1e-12
        for i in range(self.q):
            if r[i] < self.r_low[i] - tol or r[i] > self.r_high[i] + tol:
                unit = "rad" if self.dof_is_angular[i] else "m"
                return (
                    f"{self.dof_names[i]} = {r[i]:.4g} {unit} is outside the workspace "
                    f"[{self.r_low[i]:.4g}, {self.r_high[i]:.4g}] {unit}"
                )
        dist = self.end_distance_m(self.ends_from_r(r))
        limit = self.cfg.max_end_distance_ratio * self.rod_length_m
        if dist > limit:
            return (
                f"rod ends {dist:.4g} m apart on a {self.rod_length_m:.4g} m rod "
                f"(max allowed {limit:.4g} m)"
            )
        return None

    def _clamp(self, r0: np.ndarray, r1: np.ndarray) -> np.ndarray:
        """Largest feasible point on the segment r0 -> clip(r1) (the feasible set is convex)."""
        return clamp_on_segment(r0, r1, self.r_low, self.r_high,
                                lambda r: self._violation(r) is None)

    def _check_u(self, u, name: str = "u") -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if u.shape != (self.q,):
            raise ValueError(f"{name} must have shape (q,) = ({self.q},), got {u.shape}")
        if not np.all(np.isfinite(u)):
            raise ValueError(f"{name} must be finite, got {name} = {u.tolist()}")
        return u

    def _obs(self, info: dict) -> Observation:
        info.setdefault("energy_J", self.sol_.energy_J)
        info.setdefault("end_distance_m", self.end_distance_m(self.ends_))
        image = None
        if self.cfg.observation == "image":
            if getattr(self, "camera_", None) is None:
                self.camera_ = Camera(self.cfg.camera)
                self._frame_rng = np.random.default_rng(self.cfg.camera.seed)
            image, cam_info = self.camera_.render(
                self.sol_.points, self.ends_, rng=self._frame_rng
            )
            info["centerline_px_true"] = cam_info.get("centerline_px")
            info["markers_px"] = cam_info.get("markers_px")
            # gripper 0's marker, roughly known from the robot: the extractor orders the
            # centerline from the end nearest to it
            info["reference_px"] = np.asarray(cam_info["markers_px"])[0]
        return Observation(
            r=self.r_from_ends(self.ends_),
            centerline=self.sol_.points.copy(),
            image=image,
            info=info,
        )

    def _solve(self, ends, warm: RodSolution | None) -> RodSolution:
        rod = self._model()
        ends_t = (tuple(ends[0]), tuple(ends[1]))
        if warm is None:
            sol = rod.solve(ends_t, max_ratio=self.cfg.max_end_distance_ratio)
        else:
            sol = rod.solve(ends_t, warm.theta, warm.mu, self.cfg.max_end_distance_ratio)
        self.n_solves_ += 1
        if sol.method == "descent" and sol.info.get("jump_rad", 0.0) > SNAP_RAD:
            self.n_snaps_ += 1
        return sol

    def _follow(self, r_target: np.ndarray, n_sub: int) -> dict:
        """Quasi-static motion from the current pose to ``r_target`` in ``n_sub`` increments.
        Commits the state only when every increment solved."""
        r0 = self.r_from_ends(self.ends_)
        sol = self.sol_
        ends = self.ends_
        snapped = False
        iters = 0
        t0 = time.perf_counter()
        for i in range(1, n_sub + 1):
            ends = self.ends_from_r(r0 + (i / n_sub) * (r_target - r0))
            try:
                sol = self._solve(ends, sol)
            except SolverError as exc:
                raise SolverError(
                    f"rod equilibrium failed at r = {self.r_from_ends(ends).tolist()} "
                    f"(increment {i}/{n_sub}): {exc}"
                ) from exc
            # a snap-through: the branch ended and the downhill fallback moved the rod far
            snapped |= sol.method == "descent" and sol.info.get("jump_rad", 0.0) > SNAP_RAD
            iters += sol.iterations
        solve_ms = (time.perf_counter() - t0) * 1e3
        self.ends_, self.sol_ = ends, sol
        return {
            "solve_ms": solve_ms,
            "substeps": n_sub,
            "snapped": snapped,
            "iterations": iters,
            "method": sol.method,
        }

    def _n_sub(self, u: np.ndarray) -> int:
        return max(1, int(math.ceil(float(np.max(np.abs(u) / self._step)) - 1e-9)))

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None) -> Observation:
        """Rod at the configured start pose (deterministic; ``seed`` is reserved). With
        ``observation=image`` the camera's noise stream restarts from ``camera.seed``.

        The start pose's equilibrium is a cold solve (the lowest-energy minimum from a few
        guesses, 8-16 ms here), a function of the configuration alone: it is solved at the
        first reset and every later reset takes a copy of it, the same numbers (a
        100-target ``deform`` run resets 201 times). ``info["solve_ms"]`` is then the copy's
        cost and ``n_solves`` does not count it."""
        self.camera_ = None
        ends = self._start.copy()
        msg = self._violation(self.r_from_ends(ends))
        if msg is not None:
            raise InfeasibleCommandError(f"start pose infeasible: {msg}")
        t0 = time.perf_counter()
        if self._start_sol is None:
            self._start_sol = self._solve(ends, None)
        self.sol_ = self._start_sol.copy()
        self.ends_ = ends
        self.n_snaps_ = 0
        return self._obs(
            {
                "solve_ms": (time.perf_counter() - t0) * 1e3,
                "clamped": False,
                "method": self.sol_.method,
                "seed": seed,
            }
        )

    def apply(self, u) -> Observation:
        """Move the grasped DOFs by ``u`` (q,) quasi-statically; returns the new observation.

        Increments larger than ``max_step_m`` / ``max_step_rad`` are split into sub-steps.
        ``info``: ``u_applied`` (the increment actually carried out), ``clamped``,
        ``solve_ms`` (wall time of the equilibrium solves), ``substeps``, ``snapped`` (a
        branch ended and the rod snapped through), ``iterations``, ``method``, ``energy_J``,
        ``end_distance_m``.
        An infeasible target raises InfeasibleCommandError (``on_infeasible="raise"``) or is
        clipped to the feasible set (``"clamp"``, reported as ``info["clamped"] = True``).
        """
        self._require_reset()
        u = self._check_u(u)
        r0 = self.r_from_ends(self.ends_)
        target = r0 + u
        clamped = False
        msg = self._violation(target)
        if msg is not None:
            if self.cfg.on_infeasible == "raise":
                raise InfeasibleCommandError(msg)
            target = self._clamp(r0, target)
            clamped = True
        info = self._follow(target, self._n_sub(target - r0))
        info["clamped"] = clamped
        info["u_applied"] = target - r0
        return self._obs(info)

    def move_to(self, r_target, max_steps: int | None = None) -> Observation:
        """Quasi-static motion to ``r_target`` in increments within the step limits.

        With ``max_steps`` set and more increments needed, it stops after ``max_steps``
        increments along the way (``info["reached"] = False``).
        """
        self._require_reset()
        r_target = self._check_u(r_target, "r_target")
        r0 = self.r_from_ends(self.ends_)
        clamped = False
        msg = self._violation(r_target)
        if msg is not None:
            if self.cfg.on_infeasible == "raise":
                raise InfeasibleCommandError(msg)
            r_target = self._clamp(r0, r_target)
            clamped = True
        n_sub = self._n_sub(r_target - r0)
        reached = True
        if max_steps is not None and n_sub > max_steps:
            r_target = r0 + (max_steps / n_sub) * (r_target - r0)
            n_sub = max(int(max_steps), 0)
            reached = False
        if n_sub == 0:
            return self._obs(
                {"solve_ms": 0.0, "substeps": 0, "clamped": clamped, "reached": False,
                 "u_applied": np.zeros(self.q)}
            )
        info = self._follow(r_target, n_sub)
        info["clamped"] = clamped
        info["reached"] = reached
        info["u_applied"] = r_target - r0
        return self._obs(info)

    def equilibrium(self, ends) -> np.ndarray:
        """Static (N, 2) centerline in metres for end poses ((x0, y0, th0), (x1, y1, th1)).

        Warm-started from the nearest of its previous solution and the current rod state,
        so nearby queries (finite differences) stay on the branch; a far query (more than 20
        maximal increments away) is solved from a cold start. Does not change the state.
        """
        e = np.asarray(ends, dtype=float).reshape(2, 3)
        if not np.all(np.isfinite(e)):
            raise ValueError(f"ends must be finite, got {e.tolist()}")
        limit = self.cfg.max_end_distance_ratio * self.rod_length_m
        dist = self.end_distance_m(e)
        if dist > limit:
            raise InfeasibleCommandError(
                f"rod ends {dist:.4g} m apart on a {self.rod_length_m:.4g} m rod "
                f"(max allowed {limit:.4g} m)"
            )
        scale = np.array([self.cfg.max_step_m, self.cfg.max_step_m, self.cfg.max_step_rad])
        best, best_d = None, 20.0
        cands = []
        if self._eq_cache is not None:
            cands.append(self._eq_cache)
        if self.sol_ is not None:
            cands.append((self.ends_, self.sol_))
        for ce, cs in cands:
            d = float(np.max(np.abs(e - ce) / scale))
            if d <= best_d:
                best, best_d = cs, d
        sol = self._solve(e, best)
        self._eq_cache = (e.copy(), sol)
        return sol.points.copy()

    def step_constraints(self, max_step) -> StepConstraints:
        """The limits on the next increment u at the current pose (see
        :class:`~rodexp.interfaces.StepConstraints`): the workspace box and the angle range
        as bounds, and the end distance ``|p1 - p0| <= max_end_distance_ratio * L`` as an
        exact :class:`~rodexp.interfaces.DistanceLimit` (d = p1 - p0, changed by M u)."""
        self._require_reset()
        r = self.ends_[self._rows, self._cols]
        max_step = np.asarray(max_step, dtype=float)
        lower, upper = self.r_low - r, self.r_high - r
        none = np.zeros((0, self.q)), np.zeros(0)
        if not self._distance_moves:
            return StepConstraints(lower, upper, *none, max_step)
        d = self.ends_[1, :2] - self.ends_[0, :2]
        lim = DistanceLimit(self._distance_map, d,
                            self.cfg.max_end_distance_ratio * self.rod_length_m,
                            name="end_distance")
        return StepConstraints(lower, upper, *none, max_step, distances=(lim,))

    def sample_r(self, rng: np.random.Generator) -> np.ndarray:
        """Uniformly random feasible grasped DOFs inside the workspace bounds, with the ends
        between ``sample_min_distance_ratio`` and ``sample_max_distance_ratio`` times L apart."""
        lo = self.cfg.sample_min_distance_ratio * self.rod_length_m
        hi = self.cfg.sample_max_distance_ratio * self.rod_length_m
        base = self.ends_ if self.ends_ is not None else self._start
        for _ in range(10000):
            r = rng.uniform(self.r_low, self.r_high)
            d = self.end_distance_m(self.ends_from_r(r, base))
            if lo <= d <= hi:
                return r
        raise InfeasibleCommandError(
            "sample_r: no feasible pose found in 10000 draws; check workspace_m and the "
            "sample distance ratios"
        )

    def state(self) -> dict:
        self._require_reset()
        return {
            "r": self.r_from_ends(self.ends_).tolist(),
            "dof_names": list(self.dof_names),
            "ends": self.ends_.tolist(),
            "energy_J": float(self.sol_.energy_J),
            "end_forces_N": self.end_force_N().tolist(),
            "method": self.sol_.method,
            "n_solves": self.n_solves_,
            "n_snaps": self.n_snaps_,
        }

    def end_force_N(self) -> np.ndarray:
        """Force (x, y) in N that the rod exerts on the clamp at end 1 (from the Lagrange
        multiplier of the end-position constraint; positive x = pushed outwards when the
        ends are pressed together along x)."""
        self._require_reset()
        rod = self._model()
        return self.sol_.mu * rod.ei_ref / rod.length_m**2

    def close(self) -> None:
        self.sol_ = None
        self.ends_ = None
        self._eq_cache = None

