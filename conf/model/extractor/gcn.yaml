name: gcn
kwargs: {width: 128, n_layers: 3}
