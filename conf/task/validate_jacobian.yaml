# The paper's Jacobian validation: the gripper follows a counter-clockwise circle while the
# estimator updates; T1 and T2 per step. Sweep: rodexp -m task=validate_jacobian estimator=r1,sr1,dfp,bfgs,rls,oracle
name: validate_jacobian
center_m: [0.4, 0.4]
radius_m: 0.05
steps_per_rev: 120
revolutions: 1.0
dofs: [0, 1]
jacobian_init:
  method: explore
  n_moves: 0
  amplitude_m: 0.005
  amplitude_rad: 0.03
  return_to_start: true
  seed: 0
fit:
  samples: 3000
  seed: 12345
  max_linear_step_m: 0.01
  max_angular_step_rad: 0.1
  model: ""                   # a saved features model: path, or a train_features run id
  dataset: ""                 # fit on a generate dataset (path or run id) instead of random motions
  backend: ""                 # record the fitting shapes on this backend (e.g. sim); empty: the run's
plots: true
