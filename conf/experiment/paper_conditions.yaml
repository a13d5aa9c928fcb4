# @package _global_
# Table 2 where the estimator can matter (issue 15). In paper_table2 every estimator takes
# 33-34 steps because the 1 cm per-step limit binds on almost every step (steps ~ gripper
# travel / 0.01 m), so the estimators cannot differ. Here the limit does not bind
# (max_linear_step_m: 1.0 m, more than the whole workspace): the MPC's own gain sets each
# step, u = (A J^T J + Q)^-1 B J^T e (H = 4: B / A = 0.30 of the Gauss-Newton step), and
# how good J is decides the number of steps. Everything else is paper_table2: the paper's
# simulation layout (paper_sim, q = 2), DAE features at p = 4, the same 100 targets
# (target_seed 2021; the paper states no target distances, so the targets are those of the
# paper_table2 preset, drawn uniformly over the gripper workspace), the same convergence
# threshold and step budget. The oracle (finite differences through the simulator) is the
# floor that no estimator can beat. Time per step in the report is the paper's control
# period, 33.64 s / 58 steps = 0.58 s.
#   rodexp -m +experiment=paper_conditions hydra/launcher=joblib hydra.launcher.n_jobs=2
#   rodexp task=report      # section "Ranking": steps per estimator with bootstrap CIs
defaults:
  - override /task: deform
  - override /backend: sim
  - override /features: dae
  - override /controller: mpc

hydra:
  sweeper:
    params:
      estimator: r1,sr1,dfp,bfgs,oracle
      # the paper's J0 (exploratory moves) and a poor one (identity), which the estimator
      # must correct online: the harder case
      task.servo.jacobian_init.method: explore,identity

backend:
  layout: paper_sim
features:
  p: 4
controller:
  constraints: none           # the paper's closed form (eq. 34): the paper's controller, so
                              # only the estimator differs from the paper's set-up
task:
  n_targets: 100
  target_seed: 2021
  servo:
    max_linear_step_m: 1.0    # does not bind: the controller's gain sets the step
