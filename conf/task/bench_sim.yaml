# Speed and accuracy of the rod simulator and the paper's Fourier/SLSQP model
# (rodexp/plugins/tasks/bench_sim.py). Logs solve_ms, solve_ms_N<N>, paper_solve_ms, speedup,
# sim_shape_error_m, paper_shape_error_m, and dataset generation: generate_s (40,000 shapes,
# batched), generate_cpu_s, generate_scalar_ms_per_shape, generate_speedup, load_avg_1min.
name: bench_sim
n_steps: 400
n_points: [50, 100, 200, 400]
step_m: 0.003
step_rad: 0.015
seed: null            # null: the run's seed
paper_steps: 60
paper_n_modes: 4
reference_factor: 8   # reference model has (N - 1) * factor + 1 points
reference_steps: 60
warmup_steps: 5
generate_samples: 40000       # batched dataset generation (0: skip)
generate_walks: 64
generate_scalar_samples: 2000 # the single walk, one solve at a time, for the speed-up (0: skip)
