# The phantom with each subject's voxel grid turned by its own oblique rotation of up to 15 degrees
# (kneefm/data/phantom/generator.py, PhantomConfig.grid_rotation_deg), in its own folder: template and
# subjects no longer share their voxel staircases and triangulations, as real scans do not.
# python train.py data=phantom_oblique method=fm_optimization structure=TB
defaults:
  - phantom
  - _self_
grid_rotation_deg: 15
root: ${paths.data_dir}/phantom_n${data.n_subjects}_seed${data.seed}_oblique15
