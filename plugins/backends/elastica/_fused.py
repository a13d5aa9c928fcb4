"""The time loop of the planar gripped rod, compiled with numba around PyElastica's kernels.

PyElastica's own stepping (``PositionVerlet.step`` over a simulator collection) calls a few
dozen Python functions per time step (constraints, forcing, damping, the memory block), which
costs about 100 us per step here, more than the rod mechanics itself. :func:`run_steps` does
exactly the same position-Verlet step (the same order of operations as
``elastica.timestepper.symplectic_steppers.PositionVerlet`` with the constraints, gravity and
``AnalyticalLinearDamper(uniform_damping_constant=nu)`` that ``rod.py`` registers on the
reference path) inside one compiled loop, calling PyElastica's numba kernels for the Cosserat
mechanics (``_compute_internal_forces``, ``_compute_internal_torques``,
``_update_accelerations`` and the Rodrigues director update). ``tests/plugins/
test_elastica_backend.py`` checks that both paths give the same trajectory.

One position-Verlet step of length dt (PyElastica's order)::

    x, Q += dt/2 (v, w)             kinematic half step; grippers, plane      (constrain_values)
    f, tau = rod mechanics (x, Q)   + gravity m g, clamping couples           (forcing)
    v, w  += dt (f / m, J^-1 tau e)                                           (dynamic step)
    grippers' rates, plane; then v, w *= exp(-nu dt)    (constrain_rates, then damping)
    x, Q += dt/2 (v, w)             kinematic half step; grippers, plane      (constrain_values)

Grippers: end 0 holds node 0, end 1 the last node, in position, and clamps the tangent there
through a bending hinge between the gripper's angle and the end element (as PyElastica's own
hinges between elements; ``_clamp_couples``), added as an external couple. Between
``t_begin`` and ``t_begin + t_move`` a gripper moves at constant velocity from its pose
``ends_a[e] = (x, y, theta)`` to ``ends_b[e]``, and rests there afterwards. The plane: z and
its rates stay 0 and elements turn about d1 = e_z only (d1 is the out-of-plane director).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from elastica.rod.cosserat_rod import (
    _compute_internal_forces,
    _compute_internal_torques,
    _update_accelerations,
)
from elastica.rod.data_structures import overload_operator_kinematic_numba

__all__ = ["run_steps", "OMEGA_SIGN"]

# With d1 = e_z, PyElastica's director update turns an element with w_1 > 0 (material frame)
# counter-clockwise in the plane: dtheta/dt = OMEGA_SIGN * w_1. Checked in the tests.
OMEGA_SIGN = 1.0


@numba.njit(cache=True)
def _pose(ends_a, ends_b, t_move, t, e):
    """Gripper ``e``'s pose (x, y, theta) at local time ``t`` of the motion schedule."""
    frac = 1.0
    if t_move > 0.0:
        frac = min(max(t / t_move, 0.0), 1.0)
    return (ends_a[e, 0] + frac * (ends_b[e, 0] - ends_a[e, 0]),
            ends_a[e, 1] + frac * (ends_b[e, 1] - ends_a[e, 1]),
            ends_a[e, 2] + frac * (ends_b[e, 2] - ends_a[e, 2]))


@numba.njit(cache=True)
def _grip_values(pos, ends_a, ends_b, t_move, t):
    """End nodes at the grippers' positions."""
    for e in range(2):
        node = 0 if e == 0 else pos.shape[1] - 1
        x, y, _ = _pose(ends_a, ends_b, t_move, t, e)
        pos[0, node] = x
        pos[1, node] = y
        pos[2, node] = 0.0


@numba.njit(cache=True)
def _grip_rates(vel, ends_a, ends_b, t_move, t):
    """End nodes at the grippers' velocities."""
    moving = t_move > 0.0 and t < t_move
    for e in range(2):
        node = 0 if e == 0 else vel.shape[1] - 1
        for i in range(3):
            vel[i, node] = 0.0
        if moving:
            vel[0, node] = (ends_b[e, 0] - ends_a[e, 0]) / t_move
            vel[1, node] = (ends_b[e, 1] - ends_a[e, 1]) / t_move


@numba.njit(cache=True)
def element_angle(dirs, k):
    """In-plane tangent angle of element ``k``'s d3 director, in (-pi, pi]."""
    return math.atan2(dirs[2, 1, k], dirs[2, 0, k])


@numba.njit(cache=True)
def _wrap(a):
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


@numba.njit(cache=True)
def clamp_misfit(dirs, ends_a, ends_b, t_move, t):
    """(theta_clamp - theta_element) at end 0 and end 1, wrapped to [-pi, pi)."""
    _, _, th0 = _pose(ends_a, ends_b, t_move, t, 0)
    _, _, th1 = _pose(ends_a, ends_b, t_move, t, 1)
    return (_wrap(th0 - element_angle(dirs, 0)),
            _wrap(th1 - element_angle(dirs, dirs.shape[2] - 1)))


@numba.njit(cache=True)
def _clamp_couples(dirs, ext_t, ends_a, ends_b, t_move, t, k0, k1):
    """The grippers' clamping couples on the end elements: a hinge at each end node between
    the gripper's angle and the end element, of stiffness k = EI / (dx / 2) (the half
    Voronoi length of an end node), as the sim's discretisation has. In-plane torque about
    d1 = e_z (material component 0: w_1 > 0 turns the tangent counter-clockwise)."""
    m0, m1 = clamp_misfit(dirs, ends_a, ends_b, t_move, t)
    ext_t[0, 0] += k0 * m0
    ext_t[0, dirs.shape[2] - 1] += k1 * m1


@numba.njit(cache=True)
def _plane_values(pos):
    for k in range(pos.shape[1]):
        pos[2, k] = 0.0


@numba.njit(cache=True)
def _plane_rates(vel, omg):
    for k in range(vel.shape[1]):
        vel[2, k] = 0.0
    for k in range(omg.shape[1]):
        omg[1, k] = 0.0
        omg[2, k] = 0.0


@numba.njit(cache=True)
def max_speed(vel, omg, half_lengths):
    """Largest speed in the rod: interior nodes |v|, elements |w| * half length (m/s)."""
    vmax = 0.0
    for k in range(1, vel.shape[1] - 1):
        v = math.sqrt(vel[0, k] ** 2 + vel[1, k] ** 2 + vel[2, k] ** 2)
        vmax = max(vmax, v)
    for k in range(omg.shape[1]):
        w = math.sqrt(omg[0, k] ** 2 + omg[1, k] ** 2 + omg[2, k] ** 2) * half_lengths[k]
        vmax = max(vmax, w)
    return vmax


@numba.njit(cache=True)
def kinetic_energy(vel, omg, mass, moi):
    """Kinetic energy (J) of the interior nodes and of the elements' rotations (the end
    nodes move with the grippers)."""
    e = 0.0
    for k in range(1, vel.shape[1] - 1):
        e += 0.5 * mass[k] * (vel[0, k] ** 2 + vel[1, k] ** 2 + vel[2, k] ** 2)
    for k in range(omg.shape[1]):
        for i in range(3):
            e += 0.5 * moi[i, i, k] * omg[i, k] ** 2
    return e


@numba.njit(cache=True)
def run_steps(n_steps, dt, damp, gravity, k0, k1, t, t_begin, t_move, ends_a, ends_b,
              pos, vel, dirs, omg, acc, alpha, mass, inv_moi, moi, volume, lengths, tangents,
              radius, rest_lengths, rest_voronoi, dil, vdil, dil_rate, sigma, rest_sigma,
              shear, stress, forces, bend, rest_kappa, kappa, couple, torques, ext_f, ext_t,
              ghost_e, ghost_v, half_lengths):
    """``n_steps`` position-Verlet steps from time ``t``; returns (t, peak speed (m/s) over
    the steps, energy the damper dissipated (J)). ``damp`` = exp(-nu dt), ``gravity``
    (m/s^2) along -y, ``k0``/``k1`` the clamping hinges' stiffness (N m / rad); the gripper
    schedule runs on the local time ``t - t_begin``. All arrays are the rod's, updated in place."""
    half = 0.5 * dt
    peak = 0.0
    dissipated = 0.0
    loss = 1.0 - damp * damp
    for _ in range(n_steps):
        overload_operator_kinematic_numba(half, pos, dirs, vel, omg)
        t += half
        _plane_values(pos)
        _grip_values(pos, ends_a, ends_b, t_move, t - t_begin)
        _compute_internal_forces(pos, volume, lengths, tangents, radius, rest_lengths,
                                 rest_voronoi, dil, vdil, dirs, sigma, rest_sigma, shear,
                                 stress, forces, ghost_e)
        _compute_internal_torques(pos, vel, tangents, lengths, rest_lengths, dirs,
                                  rest_voronoi, bend, rest_kappa, kappa, vdil, moi, omg,
                                  stress, couple, dil, dil_rate, torques, ghost_v)
        if gravity != 0.0:
            for k in range(mass.shape[0]):
                ext_f[1, k] += -gravity * mass[k]
        _clamp_couples(dirs, ext_t, ends_a, ends_b, t_move, t - t_begin, k0, k1)
        _update_accelerations(acc, forces, ext_f, mass, alpha, inv_moi, torques, ext_t, dil)
        for i in range(3):
            for k in range(vel.shape[1]):
                vel[i, k] += dt * acc[i, k]
            for k in range(omg.shape[1]):
                omg[i, k] += dt * alpha[i, k]
        _plane_rates(vel, omg)
        _grip_rates(vel, ends_a, ends_b, t_move, t - t_begin)
        dissipated += loss * kinetic_energy(vel, omg, mass, moi)
        for i in range(3):  # AnalyticalLinearDamper (uniform): after the constraints
            for k in range(vel.shape[1]):
                vel[i, k] *= damp
            for k in range(omg.shape[1]):
                omg[i, k] *= damp
        overload_operator_kinematic_numba(half, pos, dirs, vel, omg)
        t += half
        _plane_values(pos)
        _grip_values(pos, ends_a, ends_b, t_move, t - t_begin)
        for i in range(3):
            for k in range(ext_f.shape[1]):
                ext_f[i, k] = 0.0
            for k in range(ext_t.shape[1]):
                ext_t[i, k] = 0.0
        peak = max(peak, max_speed(vel, omg, half_lengths))
    return t, peak, dissipated


def as_float_array(x) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64)
