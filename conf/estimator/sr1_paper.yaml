# The paper's SR1 formula, literally (not well-typed at p != q; no recovery
# guarantee): rodexp/plugins/estimators
# No parameters.
# `rodexp estimator=sr1_paper --cfg job` prints the composed values.
defaults:
  - /schema/estimator/sr1_paper@_here_
  - _self_
