# Speed, accuracy, coverage and plausibility of the centerline extractors: rendered frames of
# rising difficulty (the loop's entry point, observe(), with the backend's markers), the real
# mBEST S1 masks and the same masks cut by other cables (rodexp/plugins/tasks/bench_centerline.py).
# Logs extract_ms, centerline_error_px (first extractor, clean frames), extract_ms_<name>,
# ..._<name>_<level>, real_<measure>_<name>, gaps_<measure>_<name>,
# loop_steps_per_s_<name> (vision in the loop: sim step + render + observe + encode + control); artifact
# bench_centerline.md with the paper's Table 4 and mBEST's published figures beside ours.
name: bench_centerline
extractors: [som, kmeans, thinning]
n_frames: 20                  # rod shapes (the same at every level)
difficulties: [clean, noise, blur_light, clutter, occlusion, crossed, noise50, clutter100, occlusion30, noise100, noise150, occlusion90, clutter500]
layouts: [paper_sim, dual_arm]
seed: null                    # null: the run's seed
n_points: 50                  # N, as in the paper's experiment
warmup: 2
single_thread: true           # BLAS / OpenMP / OpenCV on one thread while timing
wrong_px: 5.0                 # an accepted centerline with a larger RMS ordered error counts as wrong
real_data_dir: ""             # "": $RODEXP_SHARED_DIR/data/mbest_s1, else <repo>/../shared/data/mbest_s1
real_max_images: 100          # 0: skip the real photographs
real_n_points: 200            # points per real centerline (issue 20's coverage measure)
coverage_px: 3.0              # skeleton pixels within 3 px of the path count as covered
gap_cables: 2                 # other cables laid over each real mask for the gap masks (0: none)
loop_steps: 200               # in the loop: random-motion steps per extractor, sim + camera (0: skip)
loop_layout: paper_sim
plots: true
