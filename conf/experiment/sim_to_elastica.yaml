# @package _global_
# Transfer to a second physics: the features (DAE, p = 4) and the global layer's library
# (planner=inverse) are fitted on shapes of the sim's quasi-static inextensible elastica, and
# the servo runs on the dynamic Cosserat rod of backend=elastica (stretch, shear, dynamics,
# damping; the same layout, length, stiffness and workspace). 20 fixed targets, recorded on
# the rod the servo runs on. The method uses no model of the rod: this checks that claim on a
# rod the features were not fitted on.
#   rodexp +experiment=sim_to_elastica                          # sim-fitted, servo on elastica
#   rodexp +experiment=sim_to_elastica backend=sim              # sim-fitted, servo on sim
#   rodexp +experiment=sim_to_elastica task.fit.backend=elastica   # elastica-fitted (slow fit)
#   rodexp -m +experiment=sim_to_elastica backend=sim,elastica task.fit.backend=sim,elastica
# The fit on the sim shares its cache entry with the sim-on-sim run (same shapes, same
# features). Timings and the results: plugins/backends/elastica/README.md.
defaults:
  - override /task: deform
  - override /backend: elastica
  - override /features: dae
  - override /planner: inverse

backend:
  layout: paper_sim
features:
  p: 4
task:
  n_targets: 20
  target_seed: 2021
  fit:
    backend: sim
