# Any folder of label maps: <root>/images/<id>.nii.gz|.nii|.mhd|.nrrd, optional <root>/split.json.
# python train.py data=folder data.root=/path/to/dataset
kind: folder
root: ???
labels: {FB: 1, FC: 2, TB: 3, TCM: 4, TCL: 5}   # OAIZIB-CM
test_fraction: 0.3
seed: 0
split_tibial_cartilage: null
knee_side: right          # every subject's side unless knee_sides names it
knee_sides: null          # a CSV of id,side rows (side: left | right | L | R), e.g. /path/to/sides.csv
mirror_left: false        # true: mirror every left knee onto a right one (reflect world x; kneefm/data/sides.py)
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
