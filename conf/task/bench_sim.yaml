# Speed and accuracy of the rod simulator and the paper's Fourier/SLSQP model
# (rodexp/plugins/tasks/bench_sim.py). Logs solve_ms, solve_ms_N<N>, paper_solve_ms, speedup,
# sim_shape_error_m, paper_shape_error_m, and dataset generation: generate_s (40,000 shapes,
# batched), generate_cpu_s, generate_scalar_ms_per_shape, generate_speedup, load_avg_1min.
# Defaults: BenchSimConfig (rodexp.plugins.tasks.bench_sim), the one source;
# `rodexp task=bench_sim --cfg job` prints the composed values.
defaults:
  - /schema/task/bench_sim@_here_
  - _self_

# seed: null: the run's seed
# reference_factor: reference model has (N - 1) * factor + 1 points
# generate_samples: batched dataset generation (0: skip)
# generate_scalar_samples: the single walk, one solve at a time, for the speed-up (0: skip)
