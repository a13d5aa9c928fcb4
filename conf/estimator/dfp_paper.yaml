# The paper's DFP formula, literally (not well-typed at p != q; no recovery
# guarantee): rodexp/plugins/estimators
# No parameters.
# `rodexp estimator=dfp_paper --cfg job` prints the composed values.
defaults:
  - /schema/estimator/dfp_paper@_here_
  - _self_
