name: dfp
step: 1.0
eps: 1.0e-08
u_min: 1.0e-12
frame: learned
tau: 0.8                      # safeguard: a pair failing the cosine test at tau gets a PSB step (0 = the previous design)
