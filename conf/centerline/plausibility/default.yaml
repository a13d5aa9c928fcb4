# Plausibility checks on every extracted centerline (rodexp/plugins/centerline/plausibility.py).
# A centerline failing one is a bad frame (ObservationError naming the measure, its value,
# the limit and this key): the loop holds the robot, aborts the target after max_bad_frames.
# Defaults from measured distributions of correct centerlines (RMS <= 5 px): sim camera
# frames end_marker_rel 0.04-0.05, length_ratio 0.95-1.02; UR5 simulated cell (1500
# random-motion frames) end_marker_rel <= 0.071 (<= 3.9 widths), length_ratio >= 0.97.
# Comments only: the values are PlausibilityConfig's defaults (rodexp.plugins.centerline.plausibility).

# enabled: false: no check at all
# min_mask_coverage: >= 50 % of the rod's skeleton within w / 2 + 2 px of the centerline
# max_off_mask_frac: <= 40 % of the points off the rod mask (bridged gaps, chords)
# max_off_mask_run: no stretch off the mask longer than 40 % of the length
# max_end_marker_rel: each end within 0.1 x the rod length of its marker (when markers are known) ...
# max_end_marker_w: ... or within 3 rod widths (a marker sits a few widths beyond its end: short rods)
# expected_length_px: the rod's length in pixels; 0: learned in the loop (below) or backend info
# learn_frames: learned: the median length of the first 3 plausible frames
# min_length_ratio: length / expected length in [0.9, 1.1]
# max_jump_rel: RMS distance to the previous frame's centerline <= 0.15 x the length
