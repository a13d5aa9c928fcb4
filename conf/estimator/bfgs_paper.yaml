# The paper's BFGS formula, literally (not well-typed at p != q; no recovery
# guarantee): rodexp/plugins/estimators
# No parameters.
# `rodexp estimator=bfgs_paper --cfg job` prints the composed values.
defaults:
  - /schema/estimator/bfgs_paper@_here_
  - _self_
