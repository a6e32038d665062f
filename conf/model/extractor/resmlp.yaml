# Litany 2017 / the paper: 7 residual blocks (Linear-BN-ReLU-Linear-BN + skip, ReLU), width 352.
name: resmlp
kwargs: {width: 352, n_blocks: 7}
