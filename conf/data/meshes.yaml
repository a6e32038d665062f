# Surface meshes (.ply, .stl, .obj, .vtk), one per subject and structure: <root>/<structure>/<id>.ply
# (structure FB / TB / FC / TCM / TCL or a name such as femur) or <root>/<id>_<structure>.ply
# (kneefm/data/meshes.py). Millimetres, one world frame per subject. No meshing: the shapes are built
# from the meshes; template choice and Dice use the meshes rasterised at voxel_mm.
# python train.py data=meshes data.root=/path/to/meshes method=icp structure=FB
defaults:
  - folder
  - _self_
kind: meshes
labels: null              # not used: one file per structure
voxel_mm: 0.5             # grid of the rasterised meshes (template features, Dice of reconstructions)
# plausibility (folder.yaml): volume_mm3 bounds the volume each closed mesh encloses, e.g.
# 'data.plausibility.volume_mm3.FB=[2000,1500000]'; min_extent_voxels applies to the rasterised meshes only
