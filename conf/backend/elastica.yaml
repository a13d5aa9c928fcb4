# A second rod physics (rodexp/plugins/backends/elastica): a dynamic planar Cosserat rod
# (PyElastica) in the sim's grippers. Everything of the sim backend (layout, length,
# stiffness profile, gravity, workspace, limits, observation, camera) applies unchanged and
# is the sim backend's (its schema extends the sim's); switch physics with backend=elastica and nothing else.
# Each command: the grippers move at constant velocity over control_period_s per maximal
# step, then the damped rod settles until static (settle_tol_m) or settle_max_s.
# Defaults: ElasticaBackendConfig (rodexp.plugins.backends.elastica.backend), the one source;
# `rodexp backend=elastica --cfg job` prints the composed values.
defaults:
  - /schema/backend/elastica@_here_
  - _self_

# n_elements: Cosserat elements; 0 = n_points - 1 (else resampled to n_points)
# stretch_ratio: EA L^2 / EI; 1e4 ~ a solid round rod of slenderness L/d = 25
# shear_ratio: GA / EA (27/84: PyElastica's default, Poisson's ratio 0.5)
# rotary_inertia: grid (no effect on static shapes, longer time step) | section
# damping_ratio: x critical damping of the first clamped-clamped bending mode
# control_period_s: simulated time of one maximal gripper step (max_step_m / _rad)
# settle_tol_m: static when the motion still to come is below this (1 um); 0: fixed time
# settle_max_s: longest settling after a motion (simulated s)
# reset_settle_max_s: longest settling of the start shape at the first reset
# cfl: time step / stability bound 2 / omega_max
# dt_s: time step in s; 0 = from cfl
# snap_energy_ratio: snapped: one command dissipated > this x EI / L
# integrator: fused (compiled loop) | pyelastica (PyElastica's own stepper)
