# @package _global_
# The paper's comparison (Fig. 1, 7): DAE against PCA with the same latent size, p = 2, 4, 6,
# by reconstruction error on 200 held-out shapes. Run:   rodexp -m +experiment=features_vs_pca
# Six jobs under one MLflow parent run; the sweep's summary.md has the table (DAE and PCA side
# by side per p) and checks the paper's claim (DAE beats PCA at every p; p = 4 best for DAE).
#
# All six jobs train on the SAME shapes: the dataset is generated once in-process and cached
# under outputs/cache/datasets/<hash of backend config + generation settings> (file lock +
# atomic rename, so parallel jobs neither collide nor generate twice). Name a dataset from
# `rodexp task=generate` instead with task.dataset=runs:/<run id> (e.g. the paper's 40,000).
#
# Size, chosen so the sweep takes a few minutes on 2 cores: 20,000 shapes (generated once, about
# 25 s), the DAE with its default budget (at most 50 epochs, early stopping patience 10; about
# 0.5 s per epoch at 20,000 shapes, so about 25 s per DAE fit), PCA in about a second.
# Measured: 127 s for the whole sweep with the default (sequential) launcher; jobs may also run
# in parallel (hydra/launcher=joblib hydra.launcher.n_jobs=2), the dataset is still made once.
# DAE-only keys cannot be set here (features.* would also reach pca): use task.max_epochs.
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
