# @package _global_
# The paper's Table 2: R1, SR1, DFP and BFGS on the paper's simulation set-up (one end fixed,
# one gripper moving in x and y: q = 2), DAE features at p = 4, on 100 fixed targets.
#   rodexp -m +experiment=paper_table2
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
  layout: paper_sim
features:
  p: 4
task:
  n_targets: 100
  target_seed: 2021
