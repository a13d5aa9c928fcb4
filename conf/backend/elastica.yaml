# A second rod physics (rodexp/plugins/backends/elastica): a dynamic planar Cosserat rod
# (PyElastica) in the sim's grippers. Everything of the sim backend (layout, length,
# stiffness profile, gravity, workspace, limits, observation, camera) applies unchanged and
# is taken from backend/sim.yaml; switch physics with backend=elastica and nothing else.
# Each command: the grippers move at constant velocity over control_period_s per maximal
# step, then the damped rod settles until static (settle_tol_m) or settle_max_s.
defaults:
  - sim
  - _self_

name: elastica
n_elements: 49               # Cosserat elements; 0 = n_points - 1 (else resampled to n_points)
stretch_ratio: 1.0e4         # EA L^2 / EI; 1e4 ~ a solid round rod of slenderness L/d = 25
shear_ratio: 0.32142857      # GA / EA (27/84: PyElastica's default, Poisson's ratio 0.5)
rotary_inertia: grid         # grid (no effect on static shapes, longer time step) | section
damping_ratio: 1.0           # x critical damping of the first clamped-clamped bending mode
control_period_s: 0.02       # simulated time of one maximal gripper step (max_step_m / _rad)
settle_tol_m: 1.0e-6         # static when the motion still to come is below this (1 um); 0: fixed time
settle_max_s: 0.5            # longest settling after a motion (simulated s)
reset_settle_max_s: 2.0      # longest settling of the start shape at the first reset
cfl: 0.8                     # time step / stability bound 2 / omega_max
dt_s: 0.0                    # time step in s; 0 = from cfl
snap_energy_ratio: 1.0       # snapped: one command dissipated > this x EI / L
integrator: fused            # fused (compiled loop) | pyelastica (PyElastica's own stepper)
