# Optuna's TPE sampler (pip install hydra-optuna-sweeper), minimising the job's return value:
# set optimize_metric (docs/sweeps.md). The search space is hydra.sweeper.params, e.g.
#   rodexp -m hydra/sweeper=tune_tpe optimize_metric=steps "hydra.sweeper.params={controller.H: range(2,12)}"
# n_jobs is the batch size (trials asked at once); they run in parallel with
# hydra/launcher=joblib hydra.launcher.n_jobs=<n_jobs>.
defaults:
  - optuna
  - override sampler: tpe

direction: minimize
study_name: rodexp
storage: null             # in memory; each trial is an MLflow run anyway
n_trials: 40
n_jobs: 2
max_failure_rate: 1.0     # a failed trial (NaN objective) never stops the study
sampler:
  seed: 0
  n_startup_trials: 10
