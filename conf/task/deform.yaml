# Shape servoing to target shapes (the paper's experiment). See rodexp/plugins/tasks/deform.py.
# Defaults: DeformConfig (rodexp.plugins.tasks.deform) and, under servo:, the loop's
# ServoConfig (rodexp/loop.py), the one source; `rodexp --cfg job` prints the composed values.
defaults:
  - /schema/task/deform@_here_
  - _self_

# target_min_change_rel: a target differs from the start by at least this x L, RMS per point
# tol_rel: converged when the RMS point error <= tol_rel x the rod length
# tol_px: ... or <= tol_px pixels with a camera (backend.observation=image, ur5)
# servo: the loop's settings (task.servo.<key>=...)
#   max_steps: every step of every phase counts
#   max_linear_step_m: the paper's saturation, per step and DOF (and max_angular_step_rad)
#   saturation: scale (keep direction) | clip (per DOF)
#   jacobian_init:
#     method: explore | identity | random
#     n_moves: 0: 2q moves (+/- along each DOF)
#   on_bad_observation: hold (no motion until a good frame) | skip | abort
#   max_bad_frames: bad frames in a row before the target is aborted
#   divergence_ratio: estimator diverging when T2 > ratio * |y| ...
#   divergence_patience: ... this many steps in a row: it is reset to J0
#   explore_after_plan: with a planner: estimate J0 again where the planned path ends
#   revert_bad_plan: a plan that ends with T3 > plan_accept_ratio x T3 at the start: back, servo
#   refine: centerline: when the servo stalls above tol, go on on the centerline
#   refine_window: ... stalled: median |u_i| / max step over this many steps
#   refine_u_rel: ... below this, no limit active
# fit: how the features are fitted (cached under outputs/cache)
#   samples: centerlines from random gripper motions
#   max_linear_step_m: step between recorded shapes
#   model: a saved features model: path, or the run id of a train_features run
#   dataset: fit on a generate dataset: path or run id; empty: random motions
#   backend: record the fitting shapes on this backend (e.g. sim); empty: the run's
#   packaged: no cache entry yet: take the fit rodexp ships for this key (the default dae)
# diagnosis: why a target failed (rodexp/diagnosis.py); simulation truth only here
#   window: the last steps looked at
#   stall_u_rel: stalled: median |u_i| / max step below this, no limit active
#   limit_fraction: limit-bound: a limit bound the command in this share of them
#   branch_steps: branch: final pose within this many steps of the target's pose
# difficulty_edges: success split by initial RMS error / rod length
