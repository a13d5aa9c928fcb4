# @package _global_
# The paper's comparison (Fig. 1, 7): DAE against PCA with the same latent size, p = 2, 4, 6,
# by reconstruction error on 200 held-out shapes, and by the landscape of the feature error
# (which features a local servo can follow). Run:   rodexp -m +experiment=features_vs_pca
# Six jobs under one MLflow parent run; the sweep's summary.md has the table (DAE and PCA side
# by side per p: recon_error and landscape_steerable) and checks the paper's claim (DAE beats
# PCA at every p; p = 4 best for DAE).
#
# All six jobs train on the SAME shapes: the dataset is generated once in-process and cached
# under outputs/cache/datasets/<hash of backend config + generation settings> (file lock +
# atomic rename, so parallel jobs neither collide nor generate twice). Name a dataset from
# `rodexp task=generate` instead with task.dataset=runs:/<run id> (e.g. the paper's 40,000).
#
# Beside the reconstruction error, each job measures the features' landscape on 100
# (start, target) pairs of the backend (task.landscape; steerable = what a local servo
# needs; plugins/features/landscape.py): the paths are made once (cached under
# outputs/cache/landscape/<hash>) and reused by every job.
#
# Size: 20,000 shapes (generated once, about 25 s), the DAE with its default budget (4,000
# gradient steps, plateau schedule; about 50-90 s per fit on one thread of this 2-core
# machine, depending on its load), PCA in about a second; re-run at 3,000 and 20,000 shapes
# in docs/features.md. Jobs may run in parallel (hydra/launcher=joblib
# hydra.launcher.n_jobs=2); the dataset is still made once.
# DAE-only keys cannot be set here (features.* would also reach pca): use task.steps /
# task.max_epochs.
defaults:
  - override /task: train_features

task:
  n_samples: 20000
  n_test: 200

hydra:
  sweeper:
    params:
      features: dae,pca
      features.p: 2,4,6
