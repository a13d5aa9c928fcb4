# Cost of one estimator update and one controller command per shape, and the estimators'
# recovery of a random linear map (rodexp/plugins/tasks/bench_loop.py). Logs
# update_us_<name>_<p>x<q> (median), update_us_p90_..., command_us_..., recovery_median_...,
# recovery_worst_..., recovery_pass_..., update_us_max_median, step_us_<name>_<p>x<q> (update +
# step_controller command), step_us_max_median.
name: bench_loop
estimators: []          # empty: every registered estimator (except those needing a backend)
controllers: []         # empty: every registered controller
shapes: [[4, 2], [6, 6], [4, 6]]
n_updates: 2000
n_commands: 2000
warmup: 100
recovery: true
recovery_shapes: [[4, 2], [3, 3], [4, 6], [6, 6]]
recovery_draws: 40
recovery_tol: 0.01
variants: {}            # e.g. "++task.variants={sr1_tau0: {name: sr1, tau: 0.0}}": the previous SR1 beside
step_controller: mpc    # the control step (update + this command); "" = not timed
seed: null              # null: the run's seed
