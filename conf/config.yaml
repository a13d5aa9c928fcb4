# The primary config: one group per plugin kind, then the experiment preset.
# Select a plugin with GROUP=NAME, change a value with GROUP.KEY=VALUE,
# apply a preset with +experiment=NAME, sweep with -m.
defaults:
  - paths: default
  - task: deform
  - backend: sim
  - centerline: null       # only used when backend.observation=image
  - features: dae          # the paper's autoencoder (features=pca for the baseline)
  - estimator: r1
  - controller: mpc
  - planner: none          # the global layer above the local servo (none: the paper's)
  - _self_

seed: 0
# Set to a summary metric (or an arithmetic expression of them) to make each job return that
# float, e.g. for an Optuna sweep (conf/experiment/tune_mpc.yaml); null: the summary dict.
optimize_metric: null

hydra:
  run:
    dir: ${paths.output_root}/runs/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}_${task.name}
  sweep:
    dir: ${paths.output_root}/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  callbacks:
    mlflow_sweep:
      _target_: rodexp.tracking.SweepCallback
