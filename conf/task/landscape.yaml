# The feature-error landscape of a servo configuration on its deform targets, without
# servoing (rodexp/plugins/tasks/landscape.py): does ||s - s*|| fall steadily along the
# straight path from the start to each target pose? The keys mean what they mean in
# task=deform, so deform presets work unchanged:
#   rodexp -m +experiment=paper_table2 task=landscape estimator=r1 features=pca,dae features.p=2,4,6
# Metrics: landscape_steerable (share of targets where the feature error never rises on the
# path and the features' Gauss-Newton step moves the shape towards c* at every pose of it),
# landscape_gn_cos, landscape_monotone, landscape_monotone_c, landscape_rise, landscape_rank_corr.
# Paths are cached under outputs/cache/landscape/<hash> (they depend on the backend only).
name: landscape
n_targets: 100                # pairs: deform's targets 0 .. n_targets - 1
target_seed: 0
target_min_change_rel: 0.03
max_linear_step_m: 0.01       # path points at most one servo step apart
max_angular_step_rad: 0.1
min_points: 10                # per path, at least
rise_tol: 0.001               # a rise below this x the starting feature error is noise
steer_cos: 0.0                # steering: cos(shape change of the features' GN step, c* - c) >= this (0: never away)
fit:                          # the features, exactly as task=deform fits them (same cache)
  samples: 3000
  seed: 12345
  max_linear_step_m: 0.01
  max_angular_step_rad: 0.1
  model: ""
  dataset: ""
  backend: ""
