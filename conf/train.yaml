# kneefm entry point: python train.py method=<icp|fm_procrustes|fm_optimization|fmnet> structure=<FB|TB|FC|TCM|TCL|all>
defaults:
  - data: phantom
  - structure: FC
  - method: icp
  - descriptor: shot
  - trainer: cpu
  - logger: tensorboard
  - callbacks: default
  - paths: default
  - hydra: default
  - ssm: default
  - _self_
  - experiment: null

task_name: ${method.name}_${structure.name}
seed: 0
# template subject for the point maps: "auto" = the training subject closest to the population median
template: auto
# number of parallel workers for shape preparation
n_jobs: 2
# where the per-subject work runs (kneefm/parallel.py; README "Running on a cluster"):
# loky = n_jobs worker processes on this machine; dask = a dask.distributed cluster, the
# scheduler at parallel.address (tcp://host:8786) or, when null, a LocalCluster of n_jobs workers.
# n_jobs=1 is serial either way. The registration is the same, bit for bit, on both.
parallel:
  backend: loky
  address: null
# torch intra-op threads for FMNet training / inference (null: torch's default, one per core).
# Set 1 when other jobs share the cores: oversubscribed OpenMP threads make a training step
# ~10x slower (2.8 s instead of 0.23 s measured on 2 cores with one busy).
torch_threads: null
# meshing and spectrum of every shape
shape:
  target_faces: 8000
  smooth_sigma_mm: 0.5
  # the femur and tibia are marched on the smoothed mask sampled every ~1.2 mm (the 8000-face
  # bone meshes have ~2 mm edges; kneefm/geometry/meshing.py); null: every voxel
  bone_grid_mm: 1.2
  # Laplace-Beltrami eigenpairs every shape stores: the functional maps use their first
  # method.params.k (35), deep_fmap's ZoomOut grows its map to all of them
  k: 50
  # cut every shape to the part of the knee that every image of the cohort holds, shrunk by this
  # many mm (the femoral and tibial shafts end where each scan ends; kneefm/correspondence/common_extent.py);
  # null: shapes whole
  common_fov_margin_mm: null
# reuse a cached registration (same data, method, template, shapes, seed) instead of recomputing it
reuse_registration: true
# metric returned to a Hydra sweeper
optimized_metric: test/error_mean_mm
