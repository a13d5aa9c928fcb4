# Speed and accuracy of the centerline extractors on rendered frames of rising difficulty and
# on the real mBEST S1 masks (rodexp/plugins/tasks/bench_centerline.py). Logs extract_ms,
# centerline_error_px (first extractor, clean frames), extract_ms_<name>, ..._<name>_<level>,
# real_<measure>_<name>; artifact bench_centerline.md with the paper's Table 4 beside ours.
name: bench_centerline
extractors: [som, kmeans, thinning]
n_frames: 20                  # rod shapes (the same at every level)
difficulties: [clean, noise, blur_light, clutter, occlusion]
layouts: [paper_sim, dual_arm]
seed: null                    # null: the run's seed
n_points: 50                  # N, as in the paper's experiment
warmup: 2
single_thread: true           # BLAS / OpenMP / OpenCV on one thread while timing
real_data_dir: ""             # "": $RODEXP_SHARED_DIR/data/mbest_s1, else <repo>/../shared/data/mbest_s1
real_max_images: 100          # 0: skip the real photographs
coverage_px: 5.0
plots: true
