# Training of method=deep_fmap (kneefm/runs/deep_fmap.py). Steps: trainer.max_steps.
# network inputs, in this order: any of xyz, normals (rigidly pre-aligned onto the template), wks, shot
inputs: [xyz, normals, wks]
# unsupervised (ULRSSM) | soft_error (the paper's, on ICP pseudo-ground-truth) | both
loss: unsupervised
soft_error_weight: 1.0
net:
  width: 64             # DiffusionNet width (4K-vertex forward ~35 ms on one core at 64, ~92 ms at 128)
  out_dim: 64
  n_blocks: 4
  dropout: false
  lam: 100.0            # resolvent-mask regulariser of the functional-map layer (unit-area bases)
  gamma: 0.5
unsupervised:           # kneefm.models.unsupervised_losses.UnsupervisedFMapLoss
  w_bij: 1.0
  w_orth: 1.0
  w_lap: 0.0
  w_couple: 1.0
  tau: 0.07
# partial overlap: pairs whose smaller surface has < this fraction of the other's area train
# with the partial functional-map terms (Rodola et al. 2017); null = off
partial_area_ratio: null
k_eig: ${kneefm_min:35,${shape.k}}   # eigenpairs of the DiffusionNet operators (the shape's own first k_eig: no second eigensolve)
# vertices per shape in the loss's soft point maps (cost ~ their product; null = every vertex)
coupling_samples: 1000
lr: 1.0e-3
augment_rotation_deg: 10.0
n_train_subjects: 30
# soft error only: ordered pseudo-ground-truth pairs, at most (seeded, balanced; both directions
# of each ICP; null = all n (n - 1)); the steps then draw from these
max_train_pairs: 300
n_val_pairs: 3
n_samples: 1000         # soft error: source vertices per step
n_anchors: 1000         # soft error: target anchors (geodesics precomputed)
pointmap: features      # features (nearest neighbour of learned features) | fmap (the network's functional map)
# weight of the learned features in the point-map embedding of the refinement and the precise map
# (0: spectral embedding and the extrinsic channels only; 1: about the spectral embedding's spread)
feature_weight: 1.0
# the learned features' joint principal axes (template + subject) kept in that embedding (null: all
# out_dim channels): 16 of 64 give the same maps to 0.1 % at ~0.7x the time per pair
feature_dims: 16
tta_steps: 0            # test-time adaptation: steps of the unsupervised loss per template-subject pair
tta_lr: 1.0e-3
ckpt_path: null
use_best: true
