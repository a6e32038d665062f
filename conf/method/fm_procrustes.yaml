# Functional map by orthogonal Procrustes on descriptor coefficients (paper Eq. 4-5) + refinement.
name: fm_procrustes
params:
  k: ${shape.k}
  refine: icp       # icp | zoomout | none
  align_frame: knee # knee | scanner: the rotation every rigid alignment starts from (README "Correspondences and the scan's pose")
