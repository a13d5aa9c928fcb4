# @package _global_
# Table 2 on the dual-arm cell of the paper's experiment: two grippers, each x, y and theta
# (q = 6). The paper uses p = 4 < q, for which only convergence to a neighbourhood is
# claimed: matching 4 features leaves a 2-D family of shapes, and measured on 5 targets
# PCA p = 4 converged on none (final RMS 18 mm), p = 6 on 4 of 5. So the preset uses p = 6;
# set features.p=4 for the paper's choice. Commands that would leave the workspace or
# overstretch the rod are clipped to the feasible set (backend.on_infeasible=clamp) and
# counted (n_clamped_steps) instead of ending the target.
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
  on_infeasible: clamp
features:
  p: 6
task:
  n_targets: 100
  target_seed: 2021
