# MLP autoencoder shape features (Sec. 3.2). See rodexp/plugins/features/dae.py.
# Input: c_n = (c - mean) / scale (per-coordinate mean, one global scale); linear output.
# Training budget: a number of gradient steps, whatever the number of shapes (measured from
# 1,000 to 40,000 shapes: see the module docstring), Adam with a plateau learning-rate
# schedule, early stopping on a held-out validation loss, the best weights kept.
name: dae
p: 4                # latent size, s = sig(W h + b) in (0, 1)^p
hidden: [256, 64]   # encoder hidden sizes; the decoder mirrors them
batch_norm: false   # BatchNorm1d after each hidden layer (the experiment's variant, Sec. 5.2)
lr: 0.003           # peak Adam learning rate (paper: 1e-3 constant)
lr_schedule: plateau  # plateau | cosine (to lr * lr_final_ratio at the last step) | constant (the paper's)
lr_final_ratio: 0.01  # plateau: stop below lr * this; cosine: the last lr / lr
lr_factor: 0.3      # plateau: lr *= lr_factor after lr_patience evaluations without progress
lr_patience: 5      # plateau: evaluations without a validation loss 0.1 % below the best
batch_size: 500     # paper
steps: 4000         # gradient steps: about 50-90 s on one CPU thread (2-core machine under load)
max_epochs: null    # optional cap on passes over the training set (null: none)
eval_every: 100     # gradient steps between validation losses (curves, early stopping)
val_fraction: 0.1   # held out for early stopping and the choice of the best weights
patience: 10        # evaluations without a better validation loss before stopping
seed: 0
num_threads: 1      # torch threads during fit; 1 keeps fits reproducible
progress: true      # tqdm bar during fit
