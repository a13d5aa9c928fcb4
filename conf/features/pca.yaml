# PCA shape features, the paper's baseline (k = p). See rodexp/plugins/features/pca.py.
name: pca
p: 4                # latent size
whiten: false       # scale features to unit variance on the training set
seed: 0             # only randomised SVD solvers use it (rodexp uses the full SVD)
