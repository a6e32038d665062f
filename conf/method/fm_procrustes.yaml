# Functional map by orthogonal Procrustes on descriptor coefficients (paper Eq. 4-5) + refinement.
name: fm_procrustes
trainable: false
uses_descriptors: true
params:
  k: ${shape.k}
  refine: icp       # icp | zoomout | none
