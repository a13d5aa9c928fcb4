# @package _global_
# Tune the MPC's gains (H, alpha, rho, q_weight; eq. 32-37) with Optuna on a fixed target set,
#   rodexp -m +experiment=tune_mpc                                  # 40 trials, 2 per batch
#   rodexp -m +experiment=tune_mpc hydra/launcher=joblib hydra.launcher.n_jobs=2
#   rodexp -m +experiment=tune_mpc estimator=r1 hydra.sweeper.n_trials=100
# Needs `pip install hydra-optuna-sweeper` (works with hydra-core 1.3.8; it pins optuna 2.10).
# Each trial is an MLflow run under one parent; the sweep folder's optimization_results.yaml
# has the best gains. Objective (minimised): the median steps over the targets plus the step
# budget (max_steps) times the share of targets not reached, so a controller that "wins" by
# failing fast is not rewarded:   steps + 300 * (1 - success_rate)
# (a trial whose job fails is recorded by Optuna as failed; the study goes on).
# The tuning targets (target_seed 7) differ from the evaluation set of paper_table2 (2021):
# check tuned gains there, e.g. rodexp -m +experiment=paper_table2 controller.H=... .
defaults:
  - override /task: deform
  - override /backend: sim
  - override /features: dae
  - override /estimator: bfgs
  - override /controller: mpc
  - override /hydra/sweeper: tune_tpe

optimize_metric: steps + 300 * (1 - success_rate)

backend:
  layout: paper_sim
features:
  p: 4
task:
  n_targets: 20
  target_seed: 7
  servo:
    max_steps: 300
  plots: false

hydra:
  sweeper:
    study_name: tune_mpc
    n_trials: 40
    n_jobs: 2
    params:
      controller.H: range(2, 16)
      controller.alpha: interval(0.5, 1.0)
      controller.rho: tag(log, interval(0.05, 5.0))
      controller.q_weight: tag(log, interval(1.0e-6, 1.0e-2))
