"""The ``elastica`` backend: the sim's rod and grippers with a second physics, a dynamic planar
Cosserat rod (PyElastica).

Same contract, layouts and parameters as ``sim`` (``plugins/backends/sim/backend.py``): the
class derives from :class:`~rodexp.plugins.backends.sim.SimBackend` and keeps all of its
gripper geometry (layouts ``paper_sim``, ``dual_arm``, ``custom``; grasped DOFs ``r``; the
workspace box, angle range and end-distance limit; ``on_infeasible=raise|clamp``;
``sample_r``; ``step_constraints`` for the QP controller) and its camera; only the rod's
mechanics differ (``rod.py``): it stretches and shears, has mass and damping, and moves.

One command ``apply(u)`` (and ``move_to``):

1. **motion**: the grippers move from their poses to the commanded ones at constant
   velocity over ``substeps x control_period_s`` of simulated time, ``substeps`` =
   ceil(max |u_i| / max_step_i) as in sim (so no gripper moves faster than ``max_step_m`` or
   ``max_step_rad`` per control period); the rod follows dynamically (and snaps through
   where its branch ends, by itself);
2. **settling**: grippers at rest, the damped rod runs on until it is static: the largest
   speed in the rod (interior nodes, element rotations) divided by its decay rate (the
   smaller of the damper's and the one observed over the last check interval) is below
   ``settle_tol_m``: the motion still to come, for an exponential decay. The damper is
   kept critical for the current motion's frequency (a soft shape would otherwise creep
   overdamped; ``_settle``); that only shortens the way to the same static shape. At most
   ``settle_max_s`` (then ``info["settled"] = False``). ``settle_tol_m = 0`` always runs
   ``settle_max_s`` (a fixed time: ``settle_max_s = 0`` observes the rod still moving at the
   end of the motion, for dynamics).

Observation: the centerline in metres (``n_points`` points, equidistant in arc length of the
rest state: the nodes themselves when ``n_elements = n_points - 1``, else a cubic spline of the
nodes over their arc-length coordinate) and, with ``observation=image``, the sim camera's
frame of it. ``info``: ``u_applied``, ``clamped``, ``snapped`` (one control period dissipated
more than ``snap_energy_ratio`` x EI / L: a snap-through), ``dissipated_J``, ``settled``,
``sim_time_s`` / ``settle_s`` (simulated), ``time_steps``, ``solve_ms`` (wall time),
``peak_speed_mps``, ``max_stretch``, ``energy_J``, ``end_distance_m``.

``reset()`` starts from the sim's static shape for the start pose at the rod's resolution
(so from the stable branch) and settles it under the Cosserat mechanics; the settled start
state is cached, so later resets only copy it. ``equilibrium(ends)``: the settled shape for
end poses ``ends``, reached from the current state (or the last query) by the same motion and
settling, without changing the state; from the sim's shape for those ends when no state is
within 20 maximal steps.

``control_period_s`` (20 ms) is simulated time, shorter than a real robot's period (the
UR5 cell's is 1 s): the rod's first bending period is 40 ms, so 20 ms per centimetre is
still slow for the rod, and the settled shape does not depend on it away from snaps
(tested against 100 ms); longer periods cost proportionally more time steps.

Simulated time is not wall time: one control period costs
``(control_period_s x substeps + settle_s) / dt`` time steps; ``bench_elastica`` logs the cost.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from rodexp.interfaces import InfeasibleCommandError, SolverError
from rodexp.plugins.backends.sim.backend import SimBackend, SimBackendConfig, node_stiffness
from rodexp.plugins.backends.sim.rod import RodModel

from .rod import CosseratParams, PlanarCosseratRod, RodSnapshot

__all__ = ["ElasticaBackend", "ElasticaBackendConfig"]

EQ_WARM_STEPS = 20.0  # equilibrium(): warm start from a state within this many maximal steps
MAX_STRAIN = 3.0  # an element stretched or sheared by 300 %: the simulation diverged


@dataclass
class ElasticaBackendConfig(SimBackendConfig):
    """The sim's parameters (layout, length, stiffness profile, gravity, workspace, limits,
    camera; ``SimBackendConfig``) plus the Cosserat rod's. SI units.

    n_elements: elements of the Cosserat rod; 0 = ``n_points - 1`` (the nodes are the
    observed points). Fewer elements cost less (the time step shrinks like dx) and are
    resampled to ``n_points``.
    stretch_ratio: EA L^2 / EI (mean EI): 1e4 stretches the rod by about 0.4 % under the
    load of a clamped rod buckled to 0.7 L; larger is stiffer and costs sqrt(ratio) more time
    steps.
    shear_ratio: GA / EA (27/84 = PyElastica's default for Poisson's ratio 0.5).
    rotary_inertia: "grid" (raised to keep rotations from setting the time step; rod.py) or
    "section" (rho A EI / EA, a solid round section). No effect on static shapes.
    damping_ratio: mass-proportional damping in units of critical damping of the straight
    rod's first clamped-clamped mode (1 settles fastest).
    control_period_s: simulated time the grippers take for one step of at most max_step_m /
    max_step_rad (constant velocity).
    settle_tol_m: static when the motion still to come (speed / decay rate) is below this;
    0 = settle exactly settle_max_s.
    settle_max_s: the longest settling after a motion (simulated seconds).
    reset_settle_max_s: the longest settling of the start shape at reset.
    cfl: time step as a fraction of the stability bound 2 / omega_max (rod.py).
    dt_s: time step; 0 = from cfl.
    snap_energy_ratio: a snap-through is flagged when one control period (with the settling
    after the last) dissipates more than this times EI / L (the rod's energy scale): a snap
    releases elastic energy into motion that the damper takes out (measured: 15 EI / L in
    the sim's arch case), a quasi-static period there 0.004 to 0.05 EI / L (the most just
    before the fold).
    integrator: "fused" (compiled loop around PyElastica's kernels) or "pyelastica"
    (PyElastica's own PositionVerlet stepping; slower, the reference).
    """

    n_elements: int = 49
    stretch_ratio: float = 1.0e4
    shear_ratio: float = 27.0 / 84.0
    rotary_inertia: str = "grid"
    damping_ratio: float = 1.0
    control_period_s: float = 0.02
    settle_tol_m: float = 1.0e-6
    settle_max_s: float = 0.5
    reset_settle_max_s: float = 2.0
    cfl: float = 0.8
    dt_s: float = 0.0
    snap_energy_ratio: float = 1.0
    integrator: str = "fused"

    def validate(self) -> None:
        super().validate()
        if self.n_elements != 0 and self.n_elements < 4:
            raise ValueError(f"n_elements must be 0 (= n_points - 1) or >= 4, got "
                             f"{self.n_elements}")
        for name in ("stretch_ratio", "shear_ratio", "control_period_s", "cfl"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("damping_ratio", "settle_tol_m", "settle_max_s", "reset_settle_max_s",
                     "dt_s", "snap_energy_ratio"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.cfl > 1.0:
            raise ValueError(f"cfl must be in (0, 1] (a fraction of the stability bound), "
                             f"got {self.cfl}")
        if self.linear_density_kgpm <= 0:
            raise ValueError("linear_density_kgpm must be > 0 for a dynamic rod, got "
                             f"{self.linear_density_kgpm}")
        if self.rotary_inertia not in ("grid", "section"):
            raise ValueError(f"rotary_inertia must be 'grid' or 'section', got "
                             f"{self.rotary_inertia!r}")
        if self.integrator not in ("fused", "pyelastica"):
            raise ValueError(f"integrator must be 'fused' or 'pyelastica', got "
                             f"{self.integrator!r}")


@dataclass
class _State:
    """What the sim's ``_obs`` reads (``points``, ``energy_J``) plus the rod's snapshot."""

    points: np.ndarray  # (n_points, 2) metres
    energy_J: float
    snap: RodSnapshot
    method: str = "dynamic"


class ElasticaBackend(SimBackend):
    """Dynamic planar Cosserat rod in the sim's grippers (see the module docstring).

    ``ElasticaBackend(cfg)`` with an ``ElasticaBackend.Config`` or ``ElasticaBackend(**params)``.
    """

    Config = ElasticaBackendConfig

    def __init__(self, cfg: Any = None, **params: Any) -> None:
        super().__init__(cfg, **params)
        c = self.cfg
        self.n_elements: int = int(c.n_elements or c.n_points - 1)
        n = self.n_elements
        ei_nodes = c.stiffness * _stiffness_at(c, n + 1)  # EI at the n + 1 nodes
        self.params = CosseratParams(
            length_m=c.length_m, n_elements=n, ei_voronoi=ei_nodes[1:-1],
            ei_ends=(float(ei_nodes[0]), float(ei_nodes[-1])),
            stretch_ratio=c.stretch_ratio, shear_ratio=c.shear_ratio,
            linear_density_kgpm=c.linear_density_kgpm, gravity_mps2=c.gravity_mps2,
            rotary_inertia=c.rotary_inertia, damping_ratio=c.damping_ratio,
            cfl=c.cfl, dt_s=c.dt_s,
        )
        self._ei_nodes = ei_nodes
        self.cosserat_: PlanarCosseratRod | None = None
        self._guess_model_: RodModel | None = None
        self._start_state: _State | None = None
        self.sol_: _State | None = None
        self._eq_cache_e: tuple[np.ndarray, RodSnapshot] | None = None
        self.n_time_steps_ = 0

    # ------------------------------------------------------------------ the rod
    @property
    def dt_s(self) -> float:
        """The time step in use (s)."""
        return self.params.dt

    def _guess_model(self) -> RodModel:
        """The sim's inextensible rod at this rod's resolution (initial shapes)."""
        if self._guess_model_ is None:
            c = self.cfg
            self._guess_model_ = RodModel(c.length_m, self.n_elements + 1,
                                          stiffness=self._ei_nodes,
                                          linear_density_kgpm=c.linear_density_kgpm,
                                          gravity_mps2=c.gravity_mps2, tol=c.solver_tol)
        return self._guess_model_

    def _guess(self, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n + 1, 2) points and (n,) element angles of the sim's static shape for ``ends``."""
        ends_t = (tuple(ends[0]), tuple(ends[1]))
        sol = self._guess_model().solve(ends_t, max_ratio=self.cfg.max_end_distance_ratio)
        return sol.points, sol.theta

    def _rod(self) -> PlanarCosseratRod:
        if self.cosserat_ is None:
            raise RuntimeError("ElasticaBackend: call reset() first")
        return self.cosserat_

    def _new_rod(self, ends: np.ndarray) -> PlanarCosseratRod:
        pts, theta = self._guess(ends)
        if self.cosserat_ is None:
            self.cosserat_ = PlanarCosseratRod(self.params, pts, theta, ends,
                                               self.cfg.integrator)
        else:  # same rod, new shape
            from .rod import directors_from_angles

            r = self.cosserat_.rod
            r.position_collection[:2] = pts.T
            r.position_collection[2] = 0.0
            r.director_collection[...] = directors_from_angles(theta)
            r.velocity_collection[...] = 0.0
            r.omega_collection[...] = 0.0
            self.cosserat_.ends_a[:] = self.cosserat_.ends_b[:] = ends
            self.cosserat_.t_move = 0.0
        return self.cosserat_

    def _observed_points(self, rod: PlanarCosseratRod) -> np.ndarray:
        pts = rod.points()
        if self.n_elements + 1 == self.n_points:
            return pts
        from scipy.interpolate import CubicSpline

        s = np.linspace(0.0, 1.0, self.n_elements + 1)
        return CubicSpline(s, pts, axis=0)(np.linspace(0.0, 1.0, self.n_points))

    def _settle(self, rod: PlanarCosseratRod, max_s: float) -> dict:
        """Run the damped rod with the grippers at rest until static (module docstring).

        Every half time constant: the largest speed v, and its decay rate over the last
        interval lambda_obs = ln(v_prev / v) / interval. Static when
        v / min(nu / 2, lambda_obs) < settle_tol_m (the motion still to come).

        The damper: mass-proportional damping at a fixed nu overdamps a mode softer than
        nu / 2, which then creeps at omega^2 / nu (a rod near a fold or in a loop has modes
        down to omega_1 / 3). So at every check nu is set to critical for the frequency of
        the current motion, nu = 2 damping_ratio omega_R, omega_R the Rayleigh quotient of
        the velocity field (``PlanarCosseratRod.rayleigh_omega``; in a creep that is the
        slowest mode), never above the nominal 2 damping_ratio omega_1 nor below 1/50 of it.
        Damping only sets how fast the rod gets to its static shape, not which shape it is.
        With ``settle_tol_m = 0`` the rod runs exactly ``max_s`` at the nominal damping
        (dynamics)."""
        c = self.cfg
        p = self.params
        rod.hold()
        tol = c.settle_tol_m
        nu_nom = p.damping_nu
        nu = rod.nu = nu_nom
        t0 = rod.t
        v_prev = math.inf
        settled = False
        steps = 0
        while not settled and rod.t - t0 < max_s - 0.5 * p.dt:
            lam = max(0.5 * nu, 1e-9)
            chunk = max(1, int(round(0.5 / lam / p.dt)))
            n = min(chunk, max(1, int(math.ceil((max_s - (rod.t - t0)) / p.dt - 1e-9))))
            rod.step(n)
            steps += n
            v = rod.speed()
            strain = rod.strain_stats()
            worst = max(strain["max_stretch"], strain["max_shear"])
            if not np.isfinite(v) or not worst < MAX_STRAIN:
                rod.nu = nu_nom
                raise SolverError(
                    f"the Cosserat rod diverged (speed {v:.3g} m/s, strain {worst:.3g}) with "
                    f"dt = {p.dt:.3g} s, stretch_ratio {c.stretch_ratio:g}, shear_ratio "
                    f"{c.shear_ratio:g}, {self.n_elements} elements: lower backend.cfl; a rod "
                    "this soft in stretch and shear can also lose stability at fine resolution "
                    "(measured: stretch_ratio 1e3 with shear_ratio 0.32 at 50 elements; fine at "
                    "24 or with shear_ratio 0.032)")
            if tol > 0:
                if v == 0.0:
                    settled = True
                    break
                if v < v_prev < math.inf:
                    lam_obs = math.log(v_prev / v) / (n * p.dt)
                    settled = v / min(lam, lam_obs) < tol
                w = rod.rayleigh_omega()
                if np.isfinite(w) and nu_nom > 0:
                    nu = rod.nu = float(np.clip(2.0 * c.damping_ratio * w, nu_nom / 50, nu_nom))
            v_prev = v
        rod.nu = nu_nom
        return {"settle_s": rod.t - t0, "settled": bool(settled or tol == 0),
                "settle_steps": steps, "final_speed_mps": float(v_prev),
                "settle_nu": float(nu)}

    def _move(self, rod: PlanarCosseratRod, ends_to: np.ndarray, n_sub: int,
              settle_max_s: float) -> dict:
        """Grippers to ``ends_to`` over ``n_sub`` control periods, then settle."""
        c = self.cfg
        p = self.params
        diss0 = rod.dissipated_J
        duration = n_sub * c.control_period_s
        rod.set_motion(ends_to, duration)
        n_steps = int(math.ceil(duration / p.dt - 1e-9))
        # period by period: a snap shows as one period that dissipates far more than the rest
        peak, per_period, done = 0.0, [], 0
        for k in range(1, n_sub + 1):
            n = n_steps - done if k == n_sub else int(round(k * n_steps / n_sub)) - done
            d0 = rod.dissipated_J
            peak = max(peak, rod.step(n))
            per_period.append(rod.dissipated_J - d0)
            done += n
        if not np.isfinite(peak) or not np.all(np.isfinite(rod.rod.position_collection)):
            raise SolverError(
                f"the Cosserat rod diverged during a gripper motion with dt = {p.dt:.3g} s; "
                "lower backend.cfl or backend.dt_s")
        d0 = rod.dissipated_J
        info = self._settle(rod, settle_max_s)
        per_period[-1] += rod.dissipated_J - d0  # a snap at the end of the motion settles
        rod.replanarise()
        worst = max(per_period)
        info.update(motion_steps=n_steps, peak_speed_mps=peak,
                    dissipated_J=rod.dissipated_J - diss0, max_period_dissipated_J=worst,
                    snapped=bool(worst > c.snap_energy_ratio * self.energy_scale_J))
        return info

    @property
    def energy_scale_J(self) -> float:
        """EI / L, the rod's energy scale (J)."""
        return self.params.ei_mean / self.params.length_m

    def _state_now(self, rod: PlanarCosseratRod) -> _State:
        return _State(points=self._observed_points(rod), energy_J=rod.energy_J(),
                      snap=rod.snapshot())

    # ------------------------------------------------------------------ sim hooks
    def _require_reset(self) -> None:
        if self.ends_ is None:
            raise RuntimeError(
                "ElasticaBackend: call reset() before apply()/move_to()/state()")

    def _follow(self, r_target: np.ndarray, n_sub: int) -> dict:
        """Dynamic motion from the current pose to ``r_target`` over ``n_sub`` control
        periods, then settling. Commits the new state."""
        rod = self._rod()
        t0 = time.perf_counter()
        steps0 = rod.n_steps_total
        ends = self.ends_from_r(r_target)
        info = self._move(rod, ends, n_sub, self.cfg.settle_max_s)
        self.ends_ = ends
        self.sol_ = self._state_now(rod)
        self.n_solves_ += 1
        self.n_snaps_ += int(info["snapped"])
        self.n_time_steps_ += rod.n_steps_total - steps0
        strain = rod.strain_stats()
        info.update(
            solve_ms=(time.perf_counter() - t0) * 1e3, substeps=n_sub,
            time_steps=rod.n_steps_total - steps0,
            sim_time_s=n_sub * self.cfg.control_period_s + info["settle_s"],
            method="dynamic", iterations=rod.n_steps_total - steps0,
            max_stretch=strain["max_stretch"],
        )
        return info

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None):
        """Rod at the configured start pose, static (deterministic; ``seed`` is reserved).
        The first reset settles the sim's start shape under the Cosserat mechanics
        (``reset_settle_max_s``); later ones restore that settled state."""
        self.camera_ = None
        ends = self._start.copy()
        msg = self._violation(self.r_from_ends(ends))
        if msg is not None:
            raise InfeasibleCommandError(f"start pose infeasible: {msg}")
        t0 = time.perf_counter()
        info: dict[str, Any] = {}
        if self._start_state is None:
            rod = self._new_rod(ends)
            info = self._settle(rod, self.cfg.reset_settle_max_s)
            rod.replanarise()
            self._start_state = self._state_now(rod)
        else:
            self._rod().restore(self._start_state.snap)
            info = {"settled": True, "settle_s": 0.0}
        st = self._start_state
        self.sol_ = _State(st.points.copy(), st.energy_J, st.snap)
        self.ends_ = ends
        self.n_snaps_ = 0
        return self._obs({**info, "solve_ms": (time.perf_counter() - t0) * 1e3,
                          "clamped": False, "method": "dynamic", "seed": seed,
                          "snapped": False})

    def equilibrium(self, ends) -> np.ndarray:
        """Static (N, 2) centerline in metres for end poses ((x0, y0, th0), (x1, y1, th1)).

        Reached from the nearest of the last query and the current state (within 20 maximal
        steps; ``move_to``'s motion and settling), else from the sim's shape for ``ends``
        settled under the Cosserat mechanics. Does not change the state.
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
        cands: list[tuple[np.ndarray, RodSnapshot]] = []
        if self._eq_cache_e is not None:
            cands.append(self._eq_cache_e)
        if self.sol_ is not None and self.ends_ is not None:
            cands.append((self.ends_, self.sol_.snap))
        best, best_d = None, EQ_WARM_STEPS
        for ce, cs in cands:
            d = float(np.max(np.abs(e - ce) / scale))
            if d <= best_d:
                best, best_d = (ce, cs), d
        keep = self.cosserat_.snapshot() if self.cosserat_ is not None else None
        try:
            if best is None:
                rod = self._new_rod(e)
                self._settle(rod, self.cfg.reset_settle_max_s)
            else:
                rod = self._rod()
                rod.restore(best[1])
                n_sub = max(1, int(math.ceil(float(np.max(np.abs(e - best[0]) / scale))
                                             - 1e-9)))
                self._move(rod, e, n_sub, self.cfg.settle_max_s)
            rod.replanarise()
            pts = self._observed_points(rod)
            self._eq_cache_e = (e.copy(), rod.snapshot())
        finally:
            if keep is not None:
                self.cosserat_.restore(keep)
        return pts

    def state(self) -> dict:
        self._require_reset()
        rod = self._rod()
        return {
            "r": self.r_from_ends(self.ends_).tolist(),
            "dof_names": list(self.dof_names),
            "ends": self.ends_.tolist(),
            "energy_J": float(self.sol_.energy_J),
            "end_forces_N": self.end_force_N().tolist(),
            "method": "dynamic",
            "n_solves": self.n_solves_,
            "n_snaps": self.n_snaps_,
            "n_time_steps": self.n_time_steps_,
            "time_s": float(rod.t),
            "dt_s": self.dt_s,
        }

    def end_force_N(self) -> np.ndarray:
        """Force (x, y) in N that the rod exerts on the gripper at end 1 (the internal force
        on the last node; the sim's sign convention)."""
        self._require_reset()
        return self._rod().end_force_N()

    def close(self) -> None:
        self.sol_ = None
        self.ends_ = None
        self._eq_cache_e = None
        self._start_state = None
        self.cosserat_ = None


def _stiffness_at(c: SimBackendConfig, n_nodes: int) -> np.ndarray:
    """Relative EI (mean 1) at ``n_nodes`` equidistant points, the sim's profile."""
    import dataclasses

    return node_stiffness(dataclasses.replace(c, n_points=n_nodes))
