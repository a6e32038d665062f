# Message passing over mesh edges (torch_geometric EdgeConv), uses the mesh, not only the descriptor.
name: edgeconv
kwargs: {width: 128, n_layers: 3}
