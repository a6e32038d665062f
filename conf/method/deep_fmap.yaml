# Deep functional maps: DiffusionNet features trained with ULRSSM's unsupervised loss (no
# correspondences needed), optional test-time adaptation; the map then goes through the same
# refinement as the classical functional-map methods. `model/...` settings: conf/model/deep_fmap.yaml.
defaults:
  - /model@_global_.model: deep_fmap
name: deep_fmap
params:
  k: ${kneefm_min:35,${shape.k}}   # the learned map's basis size: 35, or shape.k when that is smaller
  refine: zoomout   # icp | zoomout | none
  zoomout_k_max: ${shape.k} # with refine=zoomout: grow the map to this many eigenpairs (null: all of the shapes'; at most shape.k)
  zoomout_step: 5   # eigenpairs added per ZoomOut iteration (35 -> 40 -> 45 -> 50, then iterations at 50 until the map repeats)
  align_frame: knee # knee | scanner: the rotation every rigid alignment starts from (README "Correspondences and the scan's pose")
  # the registration fitted to the subject by a smooth deformation of the template (README "The
  # registration as a smooth deformation"): its first deform_basis eigenfunctions span the
  # displacement (null: off); the subject pulls point-to-plane (deform_data_term: plane | point);
  # the map's points stay a prior with weight deform_map_weight (> 0 for plane); the
  # nearest-point searches weigh normals by deform_normal_weight mm
  deform_basis: ${kneefm_min:20,${shape.k}}
  deform_data_term: plane
  deform_normal_weight: 1.0
  deform_map_weight: 0.03
