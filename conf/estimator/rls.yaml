name: rls
forgetting: 0.99
delta: 1.0e+06
p_min: 0.0
p_max: 1.0e+09
u_min: 1.0e-12
