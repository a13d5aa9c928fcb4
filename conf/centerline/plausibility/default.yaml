# Plausibility checks on every extracted centerline (rodexp/plugins/centerline/plausibility.py).
# A centerline failing one is a bad frame (ObservationError naming the measure, its value,
# the limit and this key): the loop holds the robot, aborts the target after max_bad_frames.
# Defaults from the measured distributions on the sim camera frames: correct centerlines
# have end_marker_rel 0.04-0.05 and length_ratio 0.95-1.02.
enabled: true                # false: no check at all
min_mask_coverage: 0.5       # >= 50 % of the rod's skeleton within w / 2 + 2 px of the centerline
max_off_mask_frac: 0.4       # <= 40 % of the points off the rod mask (bridged gaps, chords)
max_off_mask_run: 0.4        # no stretch off the mask longer than 40 % of the length
max_end_marker_rel: 0.07     # each end within 0.07 x the rod length of its marker (when markers are known) ...
max_end_marker_w: 4.0        # ... or within 4 rod widths (a marker sits a few widths beyond its end)
expected_length_px: 0.0      # the rod's length in pixels; 0: learned in the loop (below) or backend info
learn_frames: 3              # learned: the median length of the first 3 plausible frames
min_length_ratio: 0.9        # length / expected length in [0.9, 1.1]
max_length_ratio: 1.1
max_jump_rel: 0.15           # RMS distance to the previous frame's centerline <= 0.15 x the length
