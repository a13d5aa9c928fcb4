# PCA shape features, the paper's baseline (k = p). See rodexp/plugins/features/pca.py.
# Defaults: Config (rodexp.plugins.features.pca), the one source;
# `rodexp features=pca --cfg job` prints the composed values.
defaults:
  - /schema/features/pca@_here_
  - _self_

# p: latent size
# whiten: scale features to unit variance on the training set
# seed: only randomised SVD solvers use it (rodexp uses the full SVD)
