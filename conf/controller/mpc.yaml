# The paper's MPC (eq. 32-34). form: discrete (exact minimiser) | integral | paper (eq. 34 literally)
name: mpc
H: 4
alpha: 1.0
rho: 1.0
q_weight: 1.0e-4
Q_diag: []
form: discrete
constraints: qp     # qp: workspace, angle and stretch limits inside the controller | none: the paper's
solver: quadprog    # the QP solver (any qpsolvers name: clarabel, osqp, ...)
