# Cost and cross-validation of the dynamic Cosserat backend (rodexp/plugins/tasks/bench_elastica.py).
# Logs step_ms_N<n>, step_ms_tol<i>, us_per_time_step, critical_dt_s, dt_margin,
# xval_max_err_rel; artifacts cost.md, xval.md, bench_elastica.json.
#   rodexp task=bench_elastica                     # defaults of backend=elastica
#   rodexp task=bench_elastica backend=elastica backend.stretch_ratio=1e5
# Defaults: BenchElasticaConfig (rodexp.plugins.tasks.bench_elastica), the one source;
# `rodexp task=bench_elastica --cfg job` prints the composed values.
defaults:
  - /schema/task/bench_elastica@_here_
  - _self_

# n_steps: control steps replayed per configuration
# n_elements: cost against resolution
# settle_tols_m: cost against the settling tolerance
# seed: null: the run's seed
# stability_steps: the critical time step: undamped steps without blow-up
# xval: static shapes against the closed forms and the sim
# xval_stretch_ratio: the inextensible setting
