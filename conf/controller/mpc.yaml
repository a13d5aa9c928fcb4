# The paper's MPC (eq. 32-34). form: discrete (exact minimiser) | integral | paper (eq. 34 literally)
# Defaults: MPCConfig (rodexp.plugins.controllers.mpc), the one source;
# `rodexp controller=mpc --cfg job` prints the composed values.
defaults:
  - /schema/controller/mpc@_here_
  - _self_

# constraints: qp: workspace, angle and stretch limits inside the controller | none: the paper's
# solver: the QP solver (any qpsolvers name: clarabel, osqp, ...)
# warm_start: false: solver alone (default) | true: the previous command's active limits first,
#   kept when the KKT conditions prove them optimal (the same commands to rounding, not bit for bit)
