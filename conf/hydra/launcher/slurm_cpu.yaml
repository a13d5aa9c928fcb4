# SLURM through submitit (pip install hydra-submitit-launcher): one CPU job per sweep job.
#   rodexp -m hydra/launcher=slurm_cpu hydra.launcher.partition=cpu seed=0,1,2,3 ...
# Every job runs `rodexp` on a node with the submitting shell's environment (sbatch exports
# it), so set MLFLOW_TRACKING_URI to the lab's tracking server first (docs/sweeps.md):
# SQLite on a network filesystem does not take concurrent writers well. The sweep folder
# (hydra.sweep.dir, holding mlflow_parent.json) must be on a filesystem the nodes share.
defaults:
  - submitit_slurm

timeout_min: 120          # a deform job on 100 targets takes well under a minute; sweeps of
                          # train_features with the DAE take minutes: raise for long jobs
cpus_per_task: 2          # torch / BLAS threads of one job
mem_gb: 4
tasks_per_node: 1
nodes: 1
gpus_per_node: null       # CPU only (the DAE is small)
partition: null           # your cluster's CPU partition, e.g. hydra.launcher.partition=cpu
account: null
qos: null
array_parallelism: 64     # at most this many jobs of the array at once
max_num_timeout: 0        # no automatic requeue (rodexp runs are not checkpointable)
signal_delay_s: 120       # SIGUSR2/SIGTERM this long before the time limit: the run is KILLED
setup:                    # shell lines run before each job, e.g. activate the venv
  - export OMP_NUM_THREADS=${hydra.launcher.cpus_per_task}
  - export MKL_NUM_THREADS=${hydra.launcher.cpus_per_task}
