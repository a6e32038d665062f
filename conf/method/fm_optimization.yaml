# Functional map on the Stiefel manifold with a Dirichlet-energy term (paper Eq. 6) + refinement.
name: fm_optimization
params:
  k: ${kneefm_min:35,${shape.k}}   # the map's basis size: 35, or shape.k when that is smaller
  alpha: 1.0e-3
  refine: icp       # icp | zoomout | none
  zoomout_k_max: null # with refine=zoomout: grow the map to this many eigenpairs (null: all of the shapes'; at most shape.k)
  align_frame: knee # knee | scanner: the rotation every rigid alignment starts from (README "Correspondences and the scan's pose")
  deform_basis: null # e.g. 20: fit the registration by a smooth deformation of the template, as deep_fmap does (README "The registration as a smooth deformation"); off: the paper's method
