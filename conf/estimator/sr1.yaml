# Rectangular SR1 in the learned polar frame, with a PSB fallback:
# rodexp/plugins/estimators/broyden.py
# Defaults: SR1Config (rodexp.plugins.estimators.broyden), the one source;
# `rodexp estimator=sr1 --cfg job` prints the composed values.
defaults:
  - /schema/estimator/sr1@_here_
  - _self_

# tau: safeguard: a pair failing the cosine test at tau gets a PSB step (0 = the previous design)
