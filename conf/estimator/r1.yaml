# Broyden's rank-one update (the paper's R1 with safeguards):
# rodexp/plugins/estimators/broyden.py
# Defaults: SecantConfig (rodexp.plugins.estimators.broyden), the one source;
# `rodexp estimator=r1 --cfg job` prints the composed values.
defaults:
  - /schema/estimator/r1@_here_
  - _self_
