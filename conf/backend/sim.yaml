# Simulated planar elastic rod (rodexp/plugins/backends/sim). SI units.
# Layout presets: paper_sim (end 0 fixed at (0,0), gripper at end 1 moves in x, y; q = 2),
# dual_arm (both ends grasped in x, y, theta; q = 6), custom (set end*_dofs yourself).
# null = take the value from the layout preset.
name: sim
length_m: 0.8
n_points: 100
stiffness: 1.0               # bending stiffness EI, N m^2 (mean); shape depends on it only with gravity
stiffness_profile: uniform   # uniform | linear | exponential
stiffness_end_ratio: 1.0     # EI(end 1) / EI(end 0) for non-uniform profiles
stiffness_values: null       # any profile: relative EI at equidistant stations (overrides the above)
linear_density_kgpm: 0.05
gravity_mps2: 0.0            # along -y; 0 = rod lying on a table
layout: paper_sim            # paper_sim | dual_arm | custom
end0_dofs: null              # e.g. [x, y, theta]; [] = fixed
end1_dofs: null
end0_start: null             # [x_m, y_m, theta_rad]
end1_start: null
workspace_m: null            # [xmin, xmax, ymin, ymax] for the grasped ends
theta_range_rad: null        # grasped angles stay within start +- range
max_end_distance_ratio: 0.99 # ends farther apart than this * L: infeasible
sample_max_distance_ratio: 0.9
sample_min_distance_ratio: 0.1
max_step_m: 0.01             # quasi-static increment limits (larger commands are sub-stepped)
max_step_rad: 0.05
on_infeasible: raise         # raise | clamp
observation: centerline      # centerline (from the model, metres) | image (rendered frame -> extractor)
solver_tol: 1.0e-9
camera:                      # used with observation=image (plugins/backends/sim/camera.py)
  width: 640
  height: 480
  focal_px: 510.0
  position_m: [0.30, 0.15, 1.5]   # above the rod plane, looking down
  tilt_rad: 0.0
  rod_thickness_m: 0.012
  marker_radius_m: 0.015
  marker_gap_m: 0.01
  rod_bgr: [40, 40, 40]
  background_bgr: [225, 225, 225]
  marker_bgr: [30, 30, 220]       # red markers next to each gripper, as in the experiment
  occluder_bgr: [200, 185, 160]
  noise_sigma: 0.0                # difficulty: pixel noise (grey levels)
  blur_sigma_px: 0.0
  gain: 1.0
  offset: 0.0
  light_gradient: 0.0
  clutter: 0
  occlusion: 0.0
  seed: 0
