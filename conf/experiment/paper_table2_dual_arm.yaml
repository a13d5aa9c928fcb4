# @package _global_
# Table 2 on the dual-arm cell of the paper's experiment: two grippers, each x, y and theta
# (q = 6), DAE features at p = 4 (p < q: only convergence to a neighbourhood is claimed).
#   rodexp -m +experiment=paper_table2_dual_arm
defaults:
  - override /task: deform
  - override /backend: sim
  - override /features: dae
  - override /controller: mpc

hydra:
  sweeper:
    params:
      estimator: r1,sr1,dfp,bfgs

backend:
  layout: dual_arm
features:
  p: 4
  progress: false
task:
  n_targets: 100
  target_seed: 2021
