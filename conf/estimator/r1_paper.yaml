# The paper's R1 formula, literally (for side-by-side comparison): rodexp/plugins/estimators
# No parameters.
# `rodexp estimator=r1_paper --cfg job` prints the composed values.
defaults:
  - /schema/estimator/r1_paper@_here_
  - _self_
