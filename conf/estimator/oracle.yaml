# The true Jacobian by central finite differences through the simulator (sim backend only):
# the reference that no online estimator can beat.
# Defaults: OracleConfig (rodexp.plugins.estimators.oracle), the one source;
# `rodexp estimator=oracle --cfg job` prints the composed values.
defaults:
  - /schema/estimator/oracle@_here_
  - _self_
