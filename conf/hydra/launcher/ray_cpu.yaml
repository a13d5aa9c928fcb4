# Ray (pip install -e ".[ray]": ray[default] and hydra-ray-launcher): each sweep job is a Ray
# task with one CPU, on a local Ray started for the sweep or on a running cluster.
#   rodexp -m hydra/launcher=ray_cpu seed=0,1,2,3 ...                       # local Ray
#   rodexp -m hydra/launcher=ray_cpu hydra.launcher.ray.init.num_cpus=2 ... # ... on 2 cores
#   RAY_ADDRESS=head-node:6379 rodexp -m hydra/launcher=ray_cpu ...         # a running cluster
# On a cluster the jobs need MLFLOW_TRACKING_URI pointing at a tracking server (forward it with
# +hydra.launcher.ray.init.runtime_env.env_vars.MLFLOW_TRACKING_URI=$MLFLOW_TRACKING_URI) and
# paths.output_root on a filesystem every node shares (the sweep folder holds
# mlflow_parent.json); docs/sweeps.md. Tested in tests/test_launchers.py.
defaults:
  - ray

ray:
  init:
    # RAY_ADDRESS unset: "local", a new local Ray for this sweep (null would attach to
    # whatever /tmp/ray/ray_current_cluster names, even a head that died without `ray stop`)
    address: ${oc.env:RAY_ADDRESS,local}
    num_cpus: null            # local Ray: CPUs it may use (null: every core); must stay null
                              # when connecting to a running cluster (ray.init refuses it)
    # the plugin would otherwise set 75 MB, which ray.init refuses when it connects to a
    # running cluster; null: Ray's default (a local Ray takes up to 30 % of the memory, used
    # only as objects arrive: rodexp passes configs and summaries, a few kB per job)
    object_store_memory: null
  remote:
    num_cpus: 1               # one CPU per job: a job uses one core fully
