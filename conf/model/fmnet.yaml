# FMNet training (paper Section 3). `model/extractor=resmlp|edgeconv|gcn` swaps the extractor.
defaults:
  - extractor: resmlp
solver: lstsq            # functional-map layer during training (Procrustes at test time)
ridge: 0.0
normalization: l2        # soft-correspondence column normalisation (Litany: l2)
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-3
scheduler: null
supervision: icp         # icp (pseudo-ground-truth, the paper) | gt (phantom's true maps)
n_train_subjects: 50
# ordered training pairs, at most (seeded, balanced; both directions of each ICP; null = all
# n (n - 1)): 300 = what trainer.max_steps (300) x batch_size (1) draws; raise it with either
max_train_pairs: 300
n_val_pairs: 5
n_samples: 1000          # ground-truth-matched vertices per shape and iteration
n_anchors: 1000          # target vertices of the soft correspondence (geodesics precomputed)
train_vertices: auto     # sampled (extractor on the sampled vertices / anchors only, Litany) | all (every vertex) | auto (sampled for resmlp, all for mesh GNNs)
batch_size: 1
ckpt_path: null          # resume training from a checkpoint
use_best: true           # test with the checkpoint of lowest val/loss
