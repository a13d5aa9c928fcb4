# The feature-error landscape of a servo configuration on its deform targets, without
# servoing (rodexp/plugins/tasks/landscape.py): does ||s - s*|| fall steadily along the
# straight path from the start to each target pose? The keys mean what they mean in
# task=deform (max_*_step_*: deform's task.servo.max_*_step_*), so deform presets that set no
# task.servo key work unchanged:
#   rodexp -m +experiment=paper_table2 task=landscape estimator=r1 features=pca,dae features.p=2,4,6
# Metrics: landscape_steerable (share of targets where the feature error never rises on the
# path and the features' Gauss-Newton step moves the shape towards c* at every pose of it),
# landscape_gn_cos, landscape_monotone, landscape_monotone_c, landscape_rise, landscape_rank_corr.
# Paths are cached under outputs/cache/landscape/<hash> (they depend on the backend only).
# Defaults: LandscapeTaskConfig (rodexp.plugins.tasks.landscape), the one source;
# `rodexp task=landscape --cfg job` prints the composed values.
defaults:
  - /schema/task/landscape@_here_
  - _self_

# n_targets: pairs: deform's targets 0 .. n_targets - 1
# max_linear_step_m: path points at most one servo step apart
# min_points: per path, at least
# rise_tol: a rise below this x the starting feature error is noise
# steer_cos: steering: cos(shape change of the features' GN step, c* - c) >= this (0: never away)
# fit: the features, exactly as task=deform fits them (same cache)
