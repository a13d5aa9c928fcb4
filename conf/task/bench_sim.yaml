# Speed and accuracy of the rod simulator and the paper's Fourier/SLSQP model
# (rodexp/plugins/tasks/bench_sim.py). Logs solve_ms, solve_ms_N<N>, paper_solve_ms, speedup,
# sim_shape_error_m, paper_shape_error_m.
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
