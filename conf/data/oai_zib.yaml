# The original OAI-ZIB release: one tibial cartilage label (4), split into medial / lateral
# plates by connected components (all right knees).
defaults:
  - folder
  - _self_
labels: {FB: 1, FC: 2, TB: 3}
split_tibial_cartilage: 4
knee_side: right
