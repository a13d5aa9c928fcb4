# Damped pseudo-inverse servo u = gain * J^+ e, for comparison with the MPC.
# Defaults: DampedPinvConfig (rodexp.plugins.controllers.mpc), the one source;
# `rodexp controller=pinv --cfg job` prints the composed values.
defaults:
  - /schema/controller/pinv@_here_
  - _self_
