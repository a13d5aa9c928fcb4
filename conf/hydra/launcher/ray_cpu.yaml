# Ray (pip install hydra-ray-launcher; it pulls ray[default], a large install): each sweep job
# is a Ray task with one CPU, on a local Ray or on a running cluster.
#   rodexp -m hydra/launcher=ray_cpu seed=0,1,2,3 ...                 # local: starts Ray
#   RAY_ADDRESS=auto rodexp -m hydra/launcher=ray_cpu ...             # on a cluster's head node
# Jobs on other machines need MLFLOW_TRACKING_URI pointing at a tracking server and the sweep
# folder (hydra.sweep.dir, holding mlflow_parent.json) on a shared filesystem (docs/sweeps.md).
defaults:
  - ray

ray:
  init:
    address: ${oc.env:RAY_ADDRESS,null}   # null: start a local Ray with every core
  remote:
    num_cpus: 1
