# Speed, accuracy, coverage and plausibility of the centerline extractors: rendered frames of
# rising difficulty (the loop's entry point, observe(), with the backend's markers), the real
# mBEST S1 masks and the same masks cut by other cables (rodexp/plugins/tasks/bench_centerline.py).
# Logs extract_ms, centerline_error_px (first extractor, clean frames), extract_ms_<name>,
# ..._<name>_<level>, real_<measure>_<name>, gaps_<measure>_<name>,
# loop_steps_per_s_<name> (vision in the loop: sim step + render + observe + encode + control); artifact
# bench_centerline.md with the paper's Table 4 and mBEST's published figures beside ours.
# Defaults: BenchCenterlineConfig (rodexp.plugins.tasks.bench_centerline), the one source;
# `rodexp task=bench_centerline --cfg job` prints the composed values.
defaults:
  - /schema/task/bench_centerline@_here_
  - _self_

# n_frames: rod shapes (the same at every level)
# seed: null: the run's seed
# n_points: N, as in the paper's experiment
# single_thread: BLAS / OpenMP / OpenCV on one thread while timing
# wrong_px: an accepted centerline with a larger RMS ordered error counts as wrong
# real_data_dir: "": $RODEXP_SHARED_DIR/data/mbest_s1, else <repo>/../shared/data/mbest_s1
# real_max_images: 0: skip the real photographs
# real_n_points: points per real centerline (issue 20's coverage measure)
# coverage_px: skeleton pixels within 3 px of the path count as covered
# gap_cables: other cables laid over each real mask for the gap masks (0: none)
# loop_steps: in the loop: random-motion steps per extractor, sim + camera (0: skip)
