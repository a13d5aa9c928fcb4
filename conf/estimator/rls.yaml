# Recursive least squares with forgetting: rodexp/plugins/estimators/rls.py
# Defaults: Config (rodexp.plugins.estimators.rls), the one source;
# `rodexp estimator=rls --cfg job` prints the composed values.
defaults:
  - /schema/estimator/rls@_here_
  - _self_
