"""A planar Cosserat rod held by two grippers, simulated with PyElastica.

Nothing here knows about plugins or the servo loop; see ``backend.py``.

The rod
-------
PyElastica's ``CosseratRod`` with ``n_elements`` straight elements of rest length
``dx = L / n_elements``, its ``n_elements + 1`` nodes the material points at arc length
``s_i = i dx``. It bends, stretches and shears (and twists, which nothing here excites).
Stiffnesses are set directly, not from a radius and a modulus:

* bending ``EI(s)`` at the interior (Voronoi) nodes: the sim's profile, mean ``stiffness``;
* stretch ``EA = stretch_ratio * mean(EI) / L^2`` and in-plane shear
  ``GA = shear_ratio * EA``, uniform. The rod is inextensible and unshearable in the limit of
  large ``stretch_ratio``; the strain under the compressive load of a clamped rod buckled to
  ``0.7 L`` (about ``40 EI / L^2``) is about ``40 / stretch_ratio``.
* mass ``rho A`` per length (the sim's ``linear_density_kgpm``, lumped on the nodes as
  PyElastica does) and rotary inertia ``J`` per length: ``section``, ``rho A EI / EA`` (a
  solid round section with the same ``EI / EA``), or ``grid`` (default),
  ``rho A (EI / EA + GA dx^2 / (4 EA))``: raised so that the rotational modes are no stiffer
  than the axial one, which halves the time steps at ``stretch_ratio = 1e5``. Neither mass nor
  rotary inertia changes a static shape; rotary inertia changes only the dynamics of waves a
  few elements long. Gravity acts on ``rho A`` along -y.

The plane: d1 (the first director) is e_z everywhere; after every kinematic step z = 0 and
after every dynamic step the out-of-plane rates are zeroed, so the rod stays planar (a real
compressed rod may also buckle out of its plane; this one cannot).

The grippers: end 0 holds node 0, end 1 the last node, at prescribed positions, and clamps
the tangent angle there through a bending hinge between the gripper's angle and the end
element, of stiffness ``EI / (dx / 2)`` (the half Voronoi length of an end node), the same
discretisation as the sim's clamped ends (``sim/rod.py``). The obvious alternative, fixing the
director of the end element (PyElastica's ``OneEndFixedBC``), holds the tangent over half an
element and makes the free rod shorter by about ``dx``: measured, 1.3 % of L off the sim's
shape at 49 elements and 0.63 % at 99 (first order in dx), against 0.1 % with the hinge.

Damping and time step
---------------------
Damping is PyElastica's ``AnalyticalLinearDamper`` (its uniform protocol, with an adjustable
constant) ``nu = 2 damping_ratio omega_1`` (mass-proportional, exact exponential, so it
imposes no step limit), ``omega_1 = 22.37 / L^2 sqrt(EI / rho A)`` the first bending mode of
the straight clamped-clamped rod: ``damping_ratio = 1`` damps that mode critically and every
mode of frequency omega >= nu / 2 decays at rate nu / 2. A softer mode (a rod near a fold or
in a loop: measured down to omega_1 / 6) is overdamped and creeps at ``omega^2 / nu``;
the backend's settling lowers ``nu`` to critical for it when it sees that (``backend.py``).

The explicit position-Verlet step is stable for ``dt < 2 / omega_max``. ``omega_max`` is
bounded above by the Gershgorin bound of the mass-normalised stiffness, summed over the
translational and rotational blocks (both positive semi-definite, so the largest eigenvalue of
the whole is at most the sum of theirs)::

    omega_max^2 <= 4 max(EA, GA) / (rho A dx^2) + (4 max(EI) / dx^2 + GA) / J

and ``dt = cfl * 2 / omega_bound``. The bound ignores the geometric stiffness of the internal
forces (small against EA here); ``cfl = 0.8`` leaves that margin. ``bench_elastica`` measures
the critical step by bisection and logs it beside ``dt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CosseratParams", "PlanarCosseratRod", "RodSnapshot", "directors_from_angles"]

OMEGA1_CLAMPED = 22.3733  # (beta_1 L)^2, first bending mode of a clamped-clamped beam


@dataclass
class CosseratParams:
    """Everything that determines the rod's mechanics (SI units)."""

    length_m: float
    n_elements: int
    ei_voronoi: np.ndarray  # (n_elements - 1,) bending stiffness at interior nodes, N m^2
    ei_ends: tuple[float, float]  # bending stiffness at the two end nodes (clamping hinges)
    stretch_ratio: float
    shear_ratio: float
    linear_density_kgpm: float
    gravity_mps2: float
    rotary_inertia: str = "grid"  # grid | section
    damping_ratio: float = 1.0
    cfl: float = 0.8
    dt_s: float = 0.0  # 0: from the stability bound

    @property
    def dx(self) -> float:
        return self.length_m / self.n_elements

    @property
    def ei_mean(self) -> float:
        return float(np.mean(self.ei_voronoi))

    @property
    def ea(self) -> float:
        return self.stretch_ratio * self.ei_mean / self.length_m**2

    @property
    def ga(self) -> float:
        return self.shear_ratio * self.ea

    @property
    def rotary_inertia_per_length(self) -> float:
        """J per unit length (kg m): ``section``: rho A EI / EA (a solid round section with
        this EI / EA); ``grid``: rho A (EI / EA + GA dx^2 / (4 EA)), the smallest that keeps
        the rotational modes no stiffer than the axial one (module docstring)."""
        j = self.linear_density_kgpm * self.ei_mean / self.ea
        if self.rotary_inertia == "grid":
            j += self.linear_density_kgpm * self.ga * self.dx**2 / (4.0 * self.ea)
        return j

    @property
    def omega1(self) -> float:
        """First bending mode of the straight clamped-clamped rod (rad/s)."""
        return OMEGA1_CLAMPED / self.length_m**2 * math.sqrt(
            self.ei_mean / self.linear_density_kgpm)

    @property
    def damping_nu(self) -> float:
        return 2.0 * self.damping_ratio * self.omega1

    @property
    def decay_rate(self) -> float:
        """Slowest decay rate of the damped modes of the straight rod (1/s)."""
        half = 0.5 * self.damping_nu
        if half <= 0:
            return 0.0
        return min(half, self.omega1**2 / half)

    @property
    def clamp_stiffness(self) -> tuple[float, float]:
        """The clamping hinges' stiffness EI / (dx / 2) at end 0 and end 1 (N m / rad)."""
        return (2.0 * self.ei_ends[0] / self.dx, 2.0 * self.ei_ends[1] / self.dx)

    @property
    def omega_bound(self) -> float:
        """Upper bound of the highest angular frequency (module docstring), rad/s."""
        dx, m = self.dx, self.linear_density_kgpm
        t2 = 4.0 * max(self.ea, self.ga) / (m * dx * dx)
        ei = max(float(np.max(self.ei_voronoi)), *self.ei_ends)
        r2 = (4.0 * ei / (dx * dx) + self.ga) / self.rotary_inertia_per_length
        return math.sqrt(t2 + r2)

    @property
    def dt(self) -> float:
        return self.dt_s if self.dt_s > 0 else self.cfl * 2.0 / self.omega_bound


@dataclass
class RodSnapshot:
    """The dynamic state of the rod: positions (3, n+1), velocities, directors (3, 3, n),
    angular velocities (3, n), the gripper poses (2, 3) and the simulated time."""

    pos: np.ndarray
    vel: np.ndarray
    dirs: np.ndarray
    omg: np.ndarray
    ends: np.ndarray
    t: float


def directors_from_angles(theta: np.ndarray) -> np.ndarray:
    """(3, 3, n) directors of planar elements with tangent angles ``theta`` (n,): rows
    d1 = e_z, d2 = d3 x d1, d3 = (cos, sin, 0)."""
    theta = np.asarray(theta, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    Q = np.zeros((3, 3, theta.size))
    Q[0, 2] = 1.0
    Q[1, 0], Q[1, 1] = s, -c
    Q[2, 0], Q[2, 1] = c, s
    return Q


class PlanarCosseratRod:
    """The PyElastica rod, its grippers and its time loop.

    ``integrator``: ``"fused"`` (the compiled loop of ``_fused.py``, the default) or
    ``"pyelastica"`` (PyElastica's own ``PositionVerlet`` over a simulator with the same
    constraints, gravity and damper: the reference the fused loop is tested against).
    """

    def __init__(self, params: CosseratParams, points: np.ndarray, theta: np.ndarray,
                 ends: np.ndarray, integrator: str = "fused") -> None:
        if integrator not in ("fused", "pyelastica"):
            raise ValueError(f"integrator must be 'fused' or 'pyelastica', got {integrator!r}")
        self.params = params
        self.integrator = integrator
        n = params.n_elements
        points = np.asarray(points, dtype=float)
        if points.shape != (n + 1, 2) or np.asarray(theta).shape != (n,):
            raise ValueError(f"initial shape must be ({n + 1}, 2) points and ({n},) angles")
        self.rod = self._make_rod(points, theta)
        self.t = 0.0
        self.ends_b = np.array(ends, dtype=float).reshape(2, 3)  # gripper poses (x, y, theta)
        self.ends_a = self.ends_b.copy()
        self.t_begin = 0.0
        self.t_move = 0.0
        self.n_steps_total = 0
        self.dissipated_J = 0.0  # energy the damper took out, accumulated over all steps
        self.nu = params.damping_nu  # the damping constant in use (1/s; settling may lower it)
        self._sim = None
        self._stepper = None
        if integrator == "pyelastica":
            self._build_simulator()
        else:
            from . import _fused

            self._fused = _fused
        r = self.rod
        self._half_lengths = 0.5 * r.rest_lengths.copy()

    # ------------------------------------------------------------------ construction
    def _make_rod(self, points: np.ndarray, theta: np.ndarray):
        import elastica as ea

        p = self.params
        n = p.n_elements
        ea_, ga, ei = p.ea, p.ga, np.asarray(p.ei_voronoi, dtype=float)
        # a radius and density consistent with rho A and EI / EA (only volume and mass use
        # them); the stiffness and inertia matrices are then set directly
        radius = 2.0 * math.sqrt(p.ei_mean / ea_)
        area = math.pi * radius * radius
        density = p.linear_density_kgpm / area
        pos = np.zeros((3, n + 1))
        pos[:2] = points.T
        start = pos[:, 0].copy()
        rod = ea.CosseratRod.straight_rod(
            n, start, np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), p.length_m,
            radius, density, youngs_modulus=ea_ / area, shear_modulus=ga / area,
            position=pos, directors=directors_from_angles(theta),
        )
        # rest lengths from the given points are dx up to round-off (equidistant points)
        rod.rest_lengths[:] = p.dx
        rod.rest_voronoi_lengths[:] = p.dx
        rod.volume[:] = area * p.dx
        rod.mass[:] = p.linear_density_kgpm * p.dx
        rod.mass[0] *= 0.5
        rod.mass[-1] *= 0.5
        rod.shear_matrix[:] = 0.0
        rod.shear_matrix[0, 0] = ga
        rod.shear_matrix[1, 1] = ga
        rod.shear_matrix[2, 2] = ea_
        rod.bend_matrix[:] = 0.0
        rod.bend_matrix[0, 0] = ei
        rod.bend_matrix[1, 1] = ei
        rod.bend_matrix[2, 2] = ei / 1.5  # twist GJ = 2 G I for nu = 0.5; not excited
        j = p.rotary_inertia_per_length * p.dx
        rod.mass_second_moment_of_inertia[:] = 0.0
        rod.inv_mass_second_moment_of_inertia[:] = 0.0
        for i, f in enumerate((1.0, 1.0, 2.0)):
            rod.mass_second_moment_of_inertia[i, i] = f * j
            rod.inv_mass_second_moment_of_inertia[i, i] = 1.0 / (f * j)
        return rod

    def _build_simulator(self) -> None:
        import elastica as ea
        from elastica.timestepper.symplectic_steppers import PositionVerlet

        owner = self

        class _Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
            pass

        from ._fused import _clamp_couples, _grip_rates, _grip_values, _plane_rates, _plane_values

        class _GripsInPlane(ea.ConstraintBase):
            """The grippers' positions and the plane, as a PyElastica constraint."""

            def constrain_values(self, system, time):
                _plane_values(system.position_collection)
                _grip_values(system.position_collection, owner.ends_a, owner.ends_b,
                             owner.t_move, time - owner.t_begin)

            def constrain_rates(self, system, time):
                _plane_rates(system.velocity_collection, system.omega_collection)
                _grip_rates(system.velocity_collection, owner.ends_a, owner.ends_b,
                            owner.t_move, time - owner.t_begin)

        class _ClampCouples(ea.NoForces):
            """The grippers' clamping hinges, as a PyElastica forcing."""

            def apply_torques(self, system, time=0.0):
                k0, k1 = owner.params.clamp_stiffness
                _clamp_couples(system.director_collection, system.external_torques,
                               owner.ends_a, owner.ends_b, owner.t_move, time - owner.t_begin,
                               k0, k1)

        p = self.params
        sim = _Sim()
        sim.append(self.rod)
        sim.constrain(self.rod).using(_GripsInPlane)
        if p.gravity_mps2:
            sim.add_forcing_to(self.rod).using(
                ea.GravityForces, acc_gravity=np.array([0.0, -p.gravity_mps2, 0.0]))
        sim.add_forcing_to(self.rod).using(_ClampCouples)
        class _UniformDamper(ea.DamperBase):
            """PyElastica's AnalyticalLinearDamper (uniform protocol: v, w *= exp(-nu dt)),
            reading the rod's current ``nu``."""

            def dampen_rates(self, system, time):
                f = math.exp(-owner.nu * owner.params.dt)
                system.velocity_collection *= f
                system.omega_collection *= f

        sim.dampen(self.rod).using(_UniformDamper)
        sim.finalize()
        self._sim = sim
        self._stepper = PositionVerlet()

    # ------------------------------------------------------------------ stepping
    def set_motion(self, ends_to: np.ndarray, duration_s: float) -> None:
        """From now, move the grippers from their current poses to ``ends_to`` (2, 3) at
        constant velocity over ``duration_s`` (0: jump), then hold them there."""
        self.ends_a[:] = self.ends_b
        self.ends_b[:] = np.asarray(ends_to, dtype=float)
        self.t_begin = self.t
        self.t_move = float(duration_s)

    def hold(self) -> None:
        """Grippers rest at their target poses (ends the motion schedule)."""
        self.ends_a[:] = self.ends_b
        self.t_move = 0.0

    def step(self, n_steps: int) -> float:
        """``n_steps`` time steps; returns the peak speed in the rod over them (m/s)."""
        if n_steps <= 0:
            return 0.0
        p = self.params
        dt = p.dt
        if self.integrator == "fused":
            r = self.rod
            damp = math.exp(-self.nu * dt)
            k0, k1 = p.clamp_stiffness
            self.t, peak, diss = self._fused.run_steps(
                int(n_steps), dt, damp, float(p.gravity_mps2), k0, k1, self.t, self.t_begin,
                self.t_move, self.ends_a, self.ends_b, r.position_collection,
                r.velocity_collection, r.director_collection, r.omega_collection,
                r.acceleration_collection, r.alpha_collection, r.mass,
                r.inv_mass_second_moment_of_inertia, r.mass_second_moment_of_inertia,
                r.volume, r.lengths, r.tangents, r.radius, r.rest_lengths,
                r.rest_voronoi_lengths, r.dilatation, r.voronoi_dilatation, r.dilatation_rate,
                r.sigma, r.rest_sigma, r.shear_matrix, r.internal_stress, r.internal_forces,
                r.bend_matrix, r.rest_kappa, r.kappa, r.internal_couple, r.internal_torques,
                r.external_forces, r.external_torques, r.ghost_elems_idx, r.ghost_voronoi_idx,
                self._half_lengths,
            )
        else:
            from ._fused import kinetic_energy, max_speed

            peak, diss = 0.0, 0.0
            gain = math.exp(2.0 * self.nu * dt) - 1.0  # K before damping = K e^{2 nu dt}
            t = np.float64(self.t)
            r = self.rod
            for _ in range(int(n_steps)):
                t = self._stepper.step(self._sim, t, np.float64(dt))
                peak = max(peak, max_speed(r.velocity_collection, r.omega_collection,
                                           self._half_lengths))
                diss += gain * kinetic_energy(r.velocity_collection, r.omega_collection,
                                              r.mass, r.mass_second_moment_of_inertia)
            self.t = float(t)
        self.n_steps_total += int(n_steps)
        self.dissipated_J += float(diss)
        return float(peak)

    def rayleigh_omega(self, eps: float = 1e-7) -> float:
        """Rayleigh-quotient frequency (rad/s) of the current velocity field (v, w):
        omega^2 = (v . K v) / (v . M v), with K v from the change of the internal forces
        along a small step ``eps`` (s) of the motion. In a slow creep the velocity field is
        the slowest mode, so this is its frequency; in general an average, >= the slowest."""
        from ._fused import kinetic_energy

        r = self.rod
        mass, moi = r.mass, r.mass_second_moment_of_inertia
        ke = kinetic_energy(r.velocity_collection, r.omega_collection, mass, moi)
        if not ke > 0:
            return math.nan
        snap = self.snapshot()
        vel, omg = r.velocity_collection.copy(), r.omega_collection.copy()
        vel[:, 0] = vel[:, -1] = 0.0  # the grippers hold the end nodes

        def accelerations():
            r.compute_internal_forces_and_torques(np.float64(self.t))
            f = r.internal_forces.copy()
            tau = r.internal_torques.copy()
            k0, k1 = self.params.clamp_stiffness
            from ._fused import clamp_misfit

            m0, m1 = clamp_misfit(r.director_collection, self.ends_b, self.ends_b, 0.0, 0.0)
            tau[0, 0] += k0 * m0
            tau[0, -1] += k1 * m1
            return f, tau

        f0, tau0 = accelerations()
        from elastica.rod.data_structures import overload_operator_kinematic_numba

        overload_operator_kinematic_numba(eps, r.position_collection, r.director_collection,
                                          vel, omg)
        f1, tau1 = accelerations()
        self.restore(snap)
        r.velocity_collection[...] = snap.vel
        r.omega_collection[...] = snap.omg
        # -(df . v) / eps = v . K v (per unit eps); torques pair with w (material frame)
        vkv = -(np.sum((f1 - f0)[:, 1:-1] * vel[:, 1:-1]) + np.sum((tau1 - tau0) * omg)) / eps
        return math.sqrt(max(vkv, 0.0) / (2.0 * ke))

    def speed(self) -> float:
        """Largest speed in the rod now (interior nodes, element rotations), m/s."""
        from ._fused import max_speed

        r = self.rod
        return float(max_speed(r.velocity_collection, r.omega_collection, self._half_lengths))

    # ------------------------------------------------------------------ state
    def snapshot(self) -> RodSnapshot:
        r = self.rod
        return RodSnapshot(r.position_collection.copy(), r.velocity_collection.copy(),
                           r.director_collection.copy(), r.omega_collection.copy(),
                           self.ends_b.copy(), self.t)

    def restore(self, snap: RodSnapshot) -> None:
        r = self.rod
        r.position_collection[...] = snap.pos
        r.velocity_collection[...] = snap.vel
        r.director_collection[...] = snap.dirs
        r.omega_collection[...] = snap.omg
        self.ends_a[:] = snap.ends
        self.ends_b[:] = snap.ends
        self.t_move = 0.0
        self.t = snap.t
        self.t_begin = snap.t
        self._update_geometry()

    def _update_geometry(self) -> None:
        """Strains and internal forces of the current state (for energies and forces)."""
        self.rod.compute_internal_forces_and_torques(np.float64(self.t))

    def points(self) -> np.ndarray:
        """(n + 1, 2) node positions in metres."""
        return self.rod.position_collection[:2].T.copy()

    def element_angles(self) -> np.ndarray:
        """(n,) tangent angle of each element's d3 director, unwrapped from end 0."""
        d3 = self.rod.director_collection[2]
        return np.unwrap(np.arctan2(d3[1], d3[0]))

    def energy_J(self) -> float:
        """Elastic energy (bending, the clamping hinges, stretch and shear) plus the gravity
        potential of the nodes relative to end 0, in joules."""
        from ._fused import clamp_misfit

        self._update_geometry()
        r = self.rod
        e = float(r.compute_bending_energy()) + float(r.compute_shear_energy())
        m = clamp_misfit(r.director_collection, self.ends_b, self.ends_b, 0.0, 0.0)
        k = self.params.clamp_stiffness
        e += 0.5 * (k[0] * m[0] ** 2 + k[1] * m[1] ** 2)
        g = self.params.gravity_mps2
        if g:
            y = r.position_collection[1]
            e += float(g * np.sum(r.mass * (y - y[0])))
        return e

    def end_force_N(self) -> np.ndarray:
        """(2,) force (x, y) in N that the rod exerts on the gripper at end 1: the internal
        force on the last node."""
        self._update_geometry()
        return self.rod.internal_forces[:2, -1].copy()

    def strain_stats(self) -> dict[str, float]:
        """Largest stretch |e - 1| and in-plane shear of the elements."""
        self._update_geometry()
        r = self.rod
        return {"max_stretch": float(np.max(np.abs(r.sigma[2]))),
                "max_shear": float(np.max(np.abs(r.sigma[1])))}

    def replanarise(self) -> None:
        """Rebuild the directors from their in-plane tangent angle (removes round-off
        drift out of the plane; exact for a planar state)."""
        theta = self.element_angles()
        self.rod.director_collection[...] = directors_from_angles(theta)
        self.rod.position_collection[2] = 0.0
