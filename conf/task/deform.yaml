# Shape servoing to target shapes (the paper's experiment). See rodexp/plugins/tasks/deform.py.
name: deform
n_targets: 1
target_seed: 0
target_min_change_rel: 0.03   # a target differs from the start by >= 3% of L RMS per point
tol_rel: 0.004                # converged when the RMS point error <= 0.4% of the rod length
tol_px: 1.5                   # ... or <= 1.5 px with a camera (backend.observation=image, ur5)
max_steps: 300
max_linear_step_m: 0.01       # the paper's saturation, per step and DOF
max_angular_step_rad: 0.1
saturation: scale             # scale (keep direction) | clip (per DOF)
jacobian_init:
  method: explore             # explore | identity | random
  n_moves: 0                  # 0: 2q moves (+/- along each DOF)
  amplitude_m: 0.005
  amplitude_rad: 0.03
  return_to_start: true
  seed: 0
on_bad_observation: hold      # hold (no motion until a good frame) | skip | abort
max_bad_frames: 10            # bad frames in a row before the target is aborted
divergence_ratio: 20.0        # estimator diverging when T2 > ratio * |y| ...
divergence_patience: 3        # ... this many steps in a row: it is reset to J0
max_estimator_resets: 5
explore_after_plan: true      # with a planner: estimate J0 again where the planned path ends
revert_bad_plan: true         # a plan that ends with T3 > ratio x T3 at the start: back, servo
plan_accept_ratio: 0.5
refine: none                  # centerline: when the servo stalls above tol, go on on the centerline
refine_window: 10             # ... stalled: median |u_i| / max step over this many steps
refine_u_rel: 0.05            # ... below this, no limit active
fit:                          # how the features are fitted (cached under outputs/cache)
  samples: 3000               # centerlines from random gripper motions
  seed: 12345
  max_linear_step_m: 0.01     # step between recorded shapes
  max_angular_step_rad: 0.1
  model: ""                   # a saved features model: path, or the run id of a train_features run
  dataset: ""                 # fit on a generate dataset: path or run id; empty: random motions
  backend: ""                 # record the fitting shapes on this backend (e.g. sim); empty: the run's
diagnosis:                    # why a target failed (rodexp/diagnosis.py); simulation truth only here
  window: 10                  # the last steps looked at
  stall_u_rel: 0.05           # stalled: median |u_i| / max step below this, no limit active
  limit_fraction: 0.3         # limit-bound: a limit bound the command in this share of them
  branch_steps: 1.0           # branch: final pose within this many steps of the target's pose
difficulty_edges: [0.1, 0.2, 0.4]   # success split by initial RMS error / rod length
plots: true
