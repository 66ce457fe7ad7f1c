"""Mesh autoencoders on a fixed face topology: quadric-error sampling, Chebyshev and FeaStNet
convolutions, CoMA, the multi-scale FeaStNet AE/VAE, the locally weighted AE, a PCA baseline."""
