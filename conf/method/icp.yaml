# Rigid ICP (Open3D): the plain centroid-aligned point-to-point ICP (10 then 3 mm) from the knees' alignment as start 0;
# principal-axes starts replace it only on a clearly better symmetric score; then nearest vertices.
name: icp
params:
  align_frame: knee # knee | scanner: the rotation the ICP starts from (README "Correspondences and the scan's pose")
  deform_basis: null # e.g. 20: fit the rigid registration by a smooth deformation of the template (non-rigid ICP; README "The registration as a smooth deformation"); off: rigid ICP
