# Fit the selected features plugin on a dataset, measure reconstruction and speed, save the
# model (rodexp/plugins/tasks/train_features.py).   rodexp task=train_features features=dae
# Metrics: recon_error (mean point distance on n_test held-out shapes, centerline units: m in
# simulation), recon_error_rms, recon_error_max, train_s, encode_ms (one centerline, CPU),
# the DAE's budget (fit_steps, fit_epochs, best_step; tag rodexp.fit_stop_reason; curves
# train_loss / val_loss / lr per gradient step) and landscape_* (the feature-error landscape).
# Artifacts: model/ (the plugin's pickle-free file + meta.json), plots/. Reuse the model with
# task.fit.model=<this run's id> in deform / validate_jacobian.
# Defaults: TrainFeaturesConfig (rodexp.plugins.tasks.train_features), the one source;
# `rodexp task=train_features --cfg job` prints the composed values.
defaults:
  - /schema/task/train_features@_here_
  - _self_

# dataset: .npz from generate | runs:/<run_id> | <run_id> | "": generate in-process
# n_samples: in-process generation only (cached under outputs/cache/datasets/<hash>)
# gen_mode: targets | walk, as task generate
# seed: data seed; null: the run's seed
# n_test: held-out test shapes (the paper's 200)
# steps: set: overrides features.steps (DAE: gradient steps); ignored by others
# max_epochs: set: overrides features.max_epochs (DAE: a cap on passes over the data)
# landscape: the feature-error landscape on straight (start, target) paths of the
                      # run's backend (plugins/features/landscape.py); n_pairs: 0 skips it
#   n_pairs: pairs drawn as deform draws its targets (start pose -> target pose)
#   seed: = the Table 2 presets' task.target_seed
#   rise_tol: a rise below this x the starting feature error is noise
#   steer_cos: steering: cos(shape change of the features' GN step, c* - c) >= this (0: never away)
