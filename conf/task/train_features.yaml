# Fit the selected features plugin on a dataset, measure reconstruction and speed, save the
# model (rodexp/plugins/tasks/train_features.py).   rodexp task=train_features features=dae
# Metrics: recon_error (mean point distance on n_test held-out shapes, centerline units: m in
# simulation), recon_error_rms, recon_error_max, train_s, encode_ms (one centerline, CPU).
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
max_epochs: null      # set: overrides features.max_epochs (DAE); ignored by plugins without it
n_plot: 4
timing_repeats: 300
plots: true
