# Deep functional maps: DiffusionNet features trained with ULRSSM's unsupervised loss (no
# correspondences needed), optional test-time adaptation; the map then goes through the same
# refinement as the classical functional-map methods. `model/...` settings: conf/model/deep_fmap.yaml.
defaults:
  - /model@_global_.model: deep_fmap
name: deep_fmap
params:
  k: ${shape.k}
  refine: icp       # icp | zoomout | none
  zoomout_k_max: null # with refine=zoomout: grow the map to this many eigenpairs (null: all of the shapes'; at most shape.k)
  align_frame: knee # knee | scanner: the rotation every rigid alignment starts from (README "Correspondences and the scan's pose")
