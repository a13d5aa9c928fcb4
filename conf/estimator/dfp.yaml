# Rectangular DFP in the learned polar frame, with a PSB fallback:
# rodexp/plugins/estimators/broyden.py
# Defaults: RankTwoConfig (rodexp.plugins.estimators.broyden), the one source;
# `rodexp estimator=dfp --cfg job` prints the composed values.
defaults:
  - /schema/estimator/dfp@_here_
  - _self_

# tau: safeguard: a pair failing the cosine test at tau gets a PSB step (0 = the previous design)
