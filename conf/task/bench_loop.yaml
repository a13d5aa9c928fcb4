# Cost of one estimator update and one controller command per shape, and the estimators'
# recovery of a random linear map (rodexp/plugins/tasks/bench_loop.py). Logs
# update_us_<name>_<p>x<q> (median), update_us_p90_..., command_us_..., recovery_median_...,
# recovery_worst_..., recovery_pass_..., update_us_max_median, step_us_<name>_<p>x<q> (update +
# step_controller command), step_us_max_median.
# Defaults: BenchLoopConfig (rodexp.plugins.tasks.bench_loop), the one source;
# `rodexp task=bench_loop --cfg job` prints the composed values.
defaults:
  - /schema/task/bench_loop@_here_
  - _self_

# estimators: empty: every registered estimator (except those needing a backend)
# controllers: empty: every registered controller
# variants: e.g. "++task.variants={sr1_tau0: {name: sr1, tau: 0.0}}": the previous SR1 beside
# step_controller: the control step (update + this command); "" = not timed
# step_params: its parameters, e.g. "++task.step_params={warm_start: true}"
# seed: null: the run's seed
