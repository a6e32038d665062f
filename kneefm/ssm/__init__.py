"""Statistical shape models: GPA, PCA / RPCA, multi-structure weights (PDM, independent,
SOMOS-CCA), fitting (exact, regularised, pose + shape) and quality metrics.

Plain numpy / scipy; no Lightning or Hydra here.
"""

from kneefm.ssm.cca import canonical_correlations, structure_correlations
from kneefm.ssm.fitting import fit_pose_and_shape, fit_shape, fit_shapes, map_coefficients
from kneefm.ssm.gpa import generalized_procrustes, generalized_procrustes_per_structure, procrustes_align
from kneefm.ssm.metrics import compactness, generalisation, specificity
from kneefm.ssm.model import ShapeModel
from kneefm.ssm.multi_structure import build_models, weighted_model
from kneefm.ssm.pca import pca
from kneefm.ssm.registered import RegisteredSet
from kneefm.ssm.rpca import principal_component_pursuit, robust_pca

__all__ = [
    "RegisteredSet", "ShapeModel", "build_models", "weighted_model", "canonical_correlations",
    "structure_correlations", "compactness", "generalisation", "specificity", "fit_pose_and_shape",
    "fit_shape", "fit_shapes", "map_coefficients", "generalized_procrustes", "generalized_procrustes_per_structure",
    "procrustes_align", "pca", "principal_component_pursuit", "robust_pca",
]
