# Dual-UR5 cell (rodexp/plugins/backends/ur5). SI units; r = [x0, y0, theta0, x1, y1, theta1]
# in the cell frame (the rod's plane, same layout as the sim's dual_arm).
# cell: simulated (default; nothing real moves) | real (ur_rtde, needs `pip install rodexp[ur5]`)
#       | replay (a recording in replay_dir).
# Real cell: rodexp backend=ur5 backend.cell=real backend.arms.0.ip=... backend.arms.1.ip=...
#            backend.camera.source=0 (try backend.dry_run=true first: nothing moves).
# Defaults: UR5Config (rodexp.plugins.backends.ur5.backend), the one source;
# `rodexp backend=ur5 --cfg job` prints the composed values.
defaults:
  - /schema/backend/ur5@_here_
  - _self_

# dry_run: everything but motion: speed commands are logged, never sent
# rod_length_m: tolerances and the gripper-distance rule
# control_period_s: s; u is sent as speedL(u / period) for one period. At 0.01 m/s, 0.5 s allows 5 mm per step: use 1.0 with deform's 0.01 m steps
# acceleration_mps2: speedL acceleration
# stop_deceleration_mps2: speedStop deceleration
# stop_each_step: speedStop after each period: no motion while the PC computes
# settle_s: wait after stopping before pose and frame are read
# arms: two arms, each: ip (e.g. 192.168.1.10; URSim: the container's address),
#   rtde_frequency (-1: controller default), cell_to_base [tx, ty, phi]
#   (p_base = R(phi) p_cell + t), theta_offset_rad (rod tangent angle minus tool yaw),
#   box (cell frame: xmin, xmax, ymin, ymax, thmin, thmax), sim_z_m (simulated cell: TCP height)
# max_linear_speed_mps: the paper's saturation, per DOF
# velocity_saturation: clip (per DOF) | scale (keep the direction)
# max_gripper_distance_ratio: x rod_length_m: never overstretch the rod
# min_gripper_distance_m: grippers never closer than this
# on_infeasible: raise (the loop ends the target) | clamp
# pose_margin_m: a measured pose may leave the box by this much before a trip
# max_z_drift_m: measured TCP height may drift this much from the first reading
# max_frame_age_s: watchdog: an older frame is stale -> stop
# frame_timeout_s: wait this long for a frame taken after the motion
# black_level: watchdog: a frame darker than this (mean grey) = rod/camera lost
# move_tol_m: move_to: reached within these tolerances
# sample_min_distance_ratio: sample_r: grippers between these x rod length apart
# camera:
#   source: device index, stream URL, video file or folder of frames
#   loop: folder: start over at the end (else no frame -> stop)
#   px_per_m: approximate image scale on the rod's plane (0 = unknown)
# record_dir: record frames, poses, commands here ("" = off; see set_record_dir)
# record_frames: png | video | none
# replay_dir: cell: replay only
# handle_signals: SIGINT / SIGTERM during a motion stop both arms
# sim: cell: simulated only
#   latency_s: speed commands take effect this late
#   pose_noise_m: noise of the measured TCP position
#   camera: overrides of the sim CameraConfig (e.g. noise_sigma: 4)
