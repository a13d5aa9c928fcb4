# Cost and cross-validation of the dynamic Cosserat backend (rodexp/plugins/tasks/bench_elastica.py).
# Logs step_ms_N<n>, step_ms_tol<i>, us_per_time_step, critical_dt_s, dt_margin,
# xval_max_err_rel; artifacts cost.md, xval.md, bench_elastica.json.
#   rodexp task=bench_elastica                     # defaults of backend=elastica
#   rodexp task=bench_elastica backend=elastica backend.stretch_ratio=1e5
name: bench_elastica
n_steps: 30                       # control steps replayed per configuration
n_elements: [12, 24, 49, 99]      # cost against resolution
settle_tols_m: [1.0e-5, 1.0e-6, 1.0e-7, 1.0e-8]   # cost against the settling tolerance
step_m: 0.005
step_rad: 0.03
seed: null                        # null: the run's seed
warmup_steps: 2
stability_steps: 3000             # the critical time step: undamped steps without blow-up
blowup_speed_mps: 100.0
xval: true                        # static shapes against the closed forms and the sim
xval_stretch_ratio: 1.0e6         # the inextensible setting
xval_n_elements: 50
stretch_ratios: [1.0e3, 1.0e4, 1.0e5, 1.0e6]
shear_ratios: [0.32142857, 0.032142857]
