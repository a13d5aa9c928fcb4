# @package _global_
# Shape servoing on the dual-UR5 cell: the simulated cell by default (the sim rod held by
# simulated arms, seen by the sim camera, through the whole UR5 code path: safety layer,
# watchdog, speedL), backend.cell=real for the real arms. Vision in the loop (SOM), PCA p = 6,
# the learned inverse model as global layer (planner=none for the paper's local servo),
# 20 targets.
#   rodexp +experiment=ur5_cell
#   rodexp -m +experiment=ur5_cell planner=none,inverse
# control_period_s = 1 s makes the arms' speed limit (0.01 m/s, 0.1 rad/s) allow the
# servo's per-step limit (1 cm, 0.1 rad); with 0.5 s the safety layer halves every step.
defaults:
  - override /task: deform
  - override /backend: ur5
  - override /centerline: som
  - override /features: pca
  - override /controller: mpc
  - override /planner: inverse

backend:
  control_period_s: 1.0
  on_infeasible: clamp
features:
  p: 6
task:
  n_targets: 20
  target_seed: 2021
