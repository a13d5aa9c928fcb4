# MLP autoencoder shape features (Sec. 3.2). See rodexp/plugins/features/dae.py.
# Input: c_n = (c - mean) / scale (per-coordinate mean, one global scale); linear output.
# Training budget: a number of gradient steps, whatever the number of shapes (measured from
# 1,000 to 40,000 shapes: see the module docstring), Adam with a plateau learning-rate
# schedule, early stopping on a held-out validation loss, the best weights kept.
# Defaults: Config (rodexp.plugins.features.dae), the one source;
# `rodexp features=dae --cfg job` prints the composed values.
defaults:
  - /schema/features/dae@_here_
  - _self_

# p: latent size, s = sig(W h + b) in (0, 1)^p
# hidden: encoder hidden sizes; the decoder mirrors them
# batch_norm: BatchNorm1d after each hidden layer (the experiment's variant, Sec. 5.2)
# lr: peak Adam learning rate (paper: 1e-3 constant)
# lr_schedule: plateau | cosine (to lr * lr_final_ratio at the last step) | constant (the paper's)
# lr_final_ratio: plateau: stop below lr * this; cosine: the last lr / lr
# lr_factor: plateau: lr *= lr_factor after lr_patience evaluations without progress
# lr_patience: plateau: evaluations without a validation loss 0.1 % below the best
# batch_size: paper
# steps: gradient steps: about 50-90 s on one CPU thread (2-core machine under load)
# max_epochs: optional cap on passes over the training set (null: none)
# eval_every: gradient steps between validation losses (curves, early stopping)
# val_fraction: held out for early stopping and the choice of the best weights
# patience: evaluations without a better validation loss before stopping
# num_threads: torch threads during fit; 1 keeps fits reproducible
# progress: tqdm bar during fit
