# FMNet (Litany 2017) trained on ICP pseudo-ground-truth; at test time Procrustes on the learned
# descriptors + the same refinement as the classical functional-map methods.
defaults:
  - /model@_global_.model: fmnet
name: fmnet
params:
  k: ${kneefm_min:35,${shape.k}}   # the map's basis size: 35, or shape.k when that is smaller
  refine: icp
  zoomout_k_max: null # with refine=zoomout: grow the map to this many eigenpairs (null: all of the shapes'; at most shape.k)
  align_frame: knee # knee | scanner: the rotation every rigid alignment starts from (README "Correspondences and the scan's pose")
  deform_basis: null # e.g. 20: fit the registration by a smooth deformation of the template, as deep_fmap does (README "The registration as a smooth deformation"); off: the paper's method
