# The embedded synthetic knee phantom (generated on first use, then reused).
kind: phantom
n_subjects: 60
seed: 0
spacing: [0.6, 0.6, 0.7]
test_fraction: 0.3
pathology_fraction: 0.25
# narrow (the phantom as before) | realistic (tibial plates vary in extent, shape and thickness like
# real ones: docs/phantom_plates.md); data=phantom_realistic selects it with its own folder
plate_variation: narrow
# under (the phantom's automatic segmentations as before: mostly under-segmentation) | realistic (plus
# over-segmentation next to the tibial plates, islands, plate merges, lost edge slices: docs/phantom_autoseg.md);
# data=phantom_autoseg_realistic selects it with its own folder
autoseg_errors: under
# 0 (the phantom as before) | up to 45: each subject's voxel grid turned by its own random oblique rotation of
# at most this many degrees (the anatomy stays; its voxelisation differs from the template's, as between
# real scans); data=phantom_oblique selects 15 with its own folder
grid_rotation_deg: 0
root: ${paths.data_dir}/phantom_n${data.n_subjects}_seed${data.seed}
labels: {FB: 1, FC: 2, TB: 3, TCM: 4, TCL: 5}
split_tibial_cartilage: null
# the phantom's knees are left knees in RAS (their lateral side has the larger x; kneefm/data/phantom/anatomy.py)
knee_side: left
max_subjects: null
# a label value in a map but not in labels: error | warn (once per file) | ignore
unknown_labels: warn
# bounds of the structure checks (kneefm/data/plausibility.py; README "Data"), for data unlike adult human
# knees in a clinical field of view (children, animals, high-resolution phantoms); null: the default.
#   volume_mm3.<S>: [lo, hi] mm^3 (0 < lo < hi) replaces S's range (FB / TB 10,000 - 1,500,000, FC 1,000 - 60,000,
#     TCM / TCL 100 - 15,000); false: no volume check for S. e.g. 'data.plausibility.volume_mm3.TCM=[50,20000]'
#   min_extent_voxels: fewest voxels a structure spans along every array axis (default 3; 1: no extent check)
plausibility:
  volume_mm3: {FB: null, TB: null, FC: null, TCM: null, TCL: null}
  min_extent_voxels: null
