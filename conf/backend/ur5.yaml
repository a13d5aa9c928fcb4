# Dual-UR5 cell (rodexp/plugins/backends/ur5). SI units; r = [x0, y0, theta0, x1, y1, theta1]
# in the cell frame (the rod's plane, same layout as the sim's dual_arm).
# cell: simulated (default; nothing real moves) | real (ur_rtde, needs `pip install rodexp[ur5]`)
#       | replay (a recording in replay_dir).
# Real cell: rodexp backend=ur5 backend.cell=real backend.arms.0.ip=... backend.arms.1.ip=...
#            backend.camera.source=0 (try backend.dry_run=true first: nothing moves).
name: ur5
cell: simulated
dry_run: false                # everything but motion: speed commands are logged, never sent
rod_length_m: 0.8             # tolerances and the gripper-distance rule
control_period_s: 0.5         # s; u is sent as speedL(u / period) for one period. At 0.01 m/s, 0.5 s allows 5 mm per step: use 1.0 with deform's 0.01 m steps
acceleration_mps2: 0.25       # speedL acceleration
stop_deceleration_mps2: 1.0   # speedStop deceleration
stop_each_step: true          # speedStop after each period: no motion while the PC computes
settle_s: 0.0                 # wait after stopping before pose and frame are read
start_r: [0.0, 0.0, 0.5, 0.6, 0.0, -0.5]
arms:                         # cell_to_base: [tx, ty, phi]: p_base = R(phi) p_cell + t
  - ip: ""                    # e.g. 192.168.1.10 (URSim: the container's address)
    rtde_frequency: -1.0      # -1: controller default
    cell_to_base: [0.45, 0.0, 0.0]
    theta_offset_rad: 0.0     # rod tangent angle minus tool yaw
    box: [-0.3, 0.28, -0.4, 0.4, -0.7, 1.7]   # cell frame: xmin, xmax, ymin, ymax, thmin, thmax
    sim_z_m: 0.3              # simulated cell only: TCP height
  - ip: ""
    rtde_frequency: -1.0
    cell_to_base: [1.05, 0.0, 3.141592653589793]
    theta_offset_rad: 0.0
    box: [0.32, 0.9, -0.4, 0.4, -1.7, 0.7]
    sim_z_m: 0.3
max_linear_speed_mps: 0.01    # the paper's saturation, per DOF
max_angular_speed_radps: 0.1
velocity_saturation: clip     # clip (per DOF) | scale (keep the direction)
max_gripper_distance_ratio: 0.95  # x rod_length_m: never overstretch the rod
min_gripper_distance_m: 0.05  # grippers never closer than this
on_infeasible: raise          # raise (the loop ends the target) | clamp
pose_margin_m: 0.01           # a measured pose may leave the box by this much before a trip
pose_margin_rad: 0.05
max_z_drift_m: 0.01           # measured TCP height may drift this much from the first reading
max_frame_age_s: 0.5          # watchdog: an older frame is stale -> stop
frame_timeout_s: 1.0          # wait this long for a frame taken after the motion
black_level: 5.0              # watchdog: a frame darker than this (mean grey) = rod/camera lost
move_tol_m: 0.0005            # move_to: reached within these tolerances
move_tol_rad: 0.005
move_max_steps: 2000
sample_min_distance_ratio: 0.3   # sample_r: grippers between these x rod length apart
sample_max_distance_ratio: 0.9
camera:
  source: "0"                 # device index, stream URL, video file or folder of frames
  width: 640
  height: 480
  fps: 30.0
  loop: false                 # folder: start over at the end (else no frame -> stop)
  px_per_m: 0.0               # approximate image scale on the rod's plane (0 = unknown)
record_dir: ""                # record frames, poses, commands here ("" = off; see set_record_dir)
record_frames: png            # png | video | none
replay_dir: ""                # cell: replay only
handle_signals: true          # SIGINT / SIGTERM during a motion stop both arms
sim:                          # cell: simulated only
  n_points: 100
  stiffness: 1.0
  gravity_mps2: 0.0
  latency_s: 0.0              # speed commands take effect this late
  pose_noise_m: 0.0           # noise of the measured TCP position
  pose_noise_rad: 0.0
  seed: 0
  camera: {}                  # overrides of the sim CameraConfig (e.g. noise_sigma: 4)
