# MLP autoencoder shape features (Sec. 3.2). See rodexp/plugins/features/dae.py.
# Input: c_n = (c - mean) / scale (per-coordinate mean, one global scale); linear output.
name: dae
p: 4                # latent size, s = sig(W h + b) in (0, 1)^p
hidden: [256, 64]   # encoder hidden sizes; the decoder mirrors them
batch_norm: false   # BatchNorm1d after each hidden layer (the experiment's variant, Sec. 5.2)
lr: 0.001           # Adam (paper)
batch_size: 500     # paper
max_epochs: 50      # 40,000 shapes at N = 100: about 1 s per epoch on one CPU thread
val_fraction: 0.1   # held out for early stopping
patience: 10        # epochs without a better validation loss before stopping
seed: 0
num_threads: 1      # torch threads during fit; 1 keeps fits reproducible
progress: true      # tqdm bar during fit
