# Simulated planar elastic rod (rodexp/plugins/backends/sim). SI units.
# Layout presets: paper_sim (end 0 fixed at (0,0), gripper at end 1 moves in x, y; q = 2),
# dual_arm (both ends grasped in x, y, theta; q = 6), custom (set end*_dofs yourself).
# null = take the value from the layout preset.
# Defaults: SimBackendConfig (rodexp.plugins.backends.sim.backend), the one source;
# `rodexp backend=sim --cfg job` prints the composed values.
defaults:
  - /schema/backend/sim@_here_
  - _self_

# stiffness: bending stiffness EI, N m^2 (mean); shape depends on it only with gravity
# stiffness_profile: uniform | linear | exponential
# stiffness_end_ratio: EI(end 1) / EI(end 0) for non-uniform profiles
# stiffness_values: any profile: relative EI at equidistant stations (overrides the above)
# gravity_mps2: along -y; 0 = rod lying on a table
# layout: paper_sim | dual_arm | custom
# end0_dofs: e.g. [x, y, theta]; [] = fixed
# end0_start: [x_m, y_m, theta_rad]
# workspace_m: [xmin, xmax, ymin, ymax] for the grasped ends
# theta_range_rad: grasped angles stay within start +- range
# max_end_distance_ratio: ends farther apart than this * L: infeasible
# max_step_m: quasi-static increment limits (larger commands are sub-stepped)
# on_infeasible: raise | clamp
# observation: centerline (from the model, metres) | image (rendered frame -> extractor)
# camera: used with observation=image (plugins/backends/sim/camera.py)
#   position_m: above the rod plane, looking down
#   marker_bgr: red markers next to each gripper, as in the experiment
#   noise_sigma: difficulty: pixel noise (grey levels)
