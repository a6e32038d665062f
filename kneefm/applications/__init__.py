"""Applications of the shape models (paper Sec. 4.2-4.3): segmentation regularisation,
missing-structure prediction, and the closed-form posterior shape model.

Plain numpy / scipy; no Lightning or Hydra here.
"""

from kneefm.applications.mesh_eval import mask_scores, mesh_scores
from kneefm.applications.missing_structure import MissingPrediction, predict_missing, predict_missing_posterior
from kneefm.applications.posterior import PosteriorShape, posterior_shape, prior_vertex_std
from kneefm.applications.seg_regularisation import (SegRegResult, StructureFit, fit_structures,
                                                    regularise_segmentation, segmentation_meshes)

__all__ = ["mask_scores", "mesh_scores", "MissingPrediction", "predict_missing", "predict_missing_posterior",
           "PosteriorShape", "posterior_shape", "prior_vertex_std", "SegRegResult", "StructureFit",
           "fit_structures", "regularise_segmentation", "segmentation_meshes"]
