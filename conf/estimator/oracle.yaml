# The true Jacobian by central finite differences through the simulator (sim backend only):
# the reference that no online estimator can beat.
name: oracle
h_m: 1.0e-4
h_rad: 1.0e-3
