# The paper's Jacobian validation: the gripper follows a counter-clockwise circle while the
# estimator updates; T1 and T2 per step. Sweep: rodexp -m task=validate_jacobian estimator=r1,sr1,dfp,bfgs,rls,oracle
# Defaults: ValidateJacobianConfig (rodexp.plugins.tasks.validate_jacobian), the one source;
# `rodexp task=validate_jacobian --cfg job` prints the composed values.
defaults:
  - /schema/task/validate_jacobian@_here_
  - _self_

# fit:
#   model: a saved features model: path, or a train_features run id
#   dataset: fit on a generate dataset (path or run id) instead of random motions
#   backend: record the fitting shapes on this backend (e.g. sim); empty: the run's
