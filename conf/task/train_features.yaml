# Fit the selected features plugin on a dataset, measure reconstruction and speed, save the
# model (rodexp/plugins/tasks/train_features.py).   rodexp task=train_features features=dae
# Metrics: recon_error (mean point distance on n_test held-out shapes, centerline units: m in
# simulation), recon_error_rms, recon_error_max, train_s, encode_ms (one centerline, CPU),
# the DAE's budget (fit_steps, fit_epochs, best_step; tag rodexp.fit_stop_reason; curves
# train_loss / val_loss / lr per gradient step) and landscape_* (the feature-error landscape).
# Artifacts: model/ (the plugin's pickle-free file + meta.json), plots/. Reuse the model with
# task.fit.model=<this run's id> in deform / validate_jacobian.
name: train_features
dataset: ""           # .npz from generate | runs:/<run_id> | <run_id> | "": generate in-process
n_samples: 10000      # in-process generation only (cached under outputs/cache/datasets/<hash>)
gen_mode: targets     # targets | walk, as task generate
step_m: 0.01
step_rad: 0.05
seed: null            # data seed; null: the run's seed
n_test: 200           # held-out test shapes (the paper's 200)
split_seed: 0
steps: null           # set: overrides features.steps (DAE: gradient steps); ignored by others
max_epochs: null      # set: overrides features.max_epochs (DAE: a cap on passes over the data)
n_plot: 4
timing_repeats: 300
plots: true
landscape:            # the feature-error landscape on straight (start, target) paths of the
                      # run's backend (plugins/features/landscape.py); n_pairs: 0 skips it
  n_pairs: 100        # pairs drawn as deform draws its targets (start pose -> target pose)
  seed: 2021          # = the Table 2 presets' task.target_seed
  min_change_rel: 0.03
  max_linear_step_m: 0.01
  max_angular_step_rad: 0.1
  min_points: 10
  rise_tol: 0.001     # a rise below this x the starting feature error is noise
  steer_cos: 0.0      # steering: cos(shape change of the features' GN step, c* - c) >= this (0: never away)
