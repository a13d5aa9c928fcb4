name: dfp
step: 1.0
eps: 1.0e-08
u_min: 1.0e-12
frame: learned
tau: 0.8
