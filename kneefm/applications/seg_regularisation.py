"""SSM-based regularisation of an automatic segmentation (Filip et al. 2021, Sec. 3 end and 4.2).

Pipeline for one subject:

1. meshes of the segmentation: :func:`kneefm.geometry.meshing.mask_to_mesh` on each structure's
   mask (a structure that is absent or too small to mesh is skipped and reported);
2. pose + shape fit of the model to those unregistered meshes (Eq. 14), with closest points
   taken **per structure** — each model structure is matched only to the mesh of the same
   structure (a single joint point cloud would pull cartilage vertices onto the adjacent bone
   surface they touch). Per iteration: (i) for each structure, every model vertex's nearest
   mesh vertex and every mesh vertex's nearest model vertex, averaged per model vertex into a
   virtual target; (ii) rigid Procrustes (no reflection) of the instance onto the virtual
   targets (a model structure cut to the images' common field of view ignores the target points
   nearest its cut, which lie past it); (iii) exact or regularised shape step (:func:`kneefm.ssm.fit_shape`) in the model
   frame. Initial pose: identity rotation, centroids matched (the paper's initialisation from
   the centroid). Stops when the symmetric mean closest-point distance changes by < ``tol``;
3. the fitted instance (template faces) voxelised on the subject's grid
   (:func:`kneefm.evaluation.voxelize_structures`; overlaps to the smaller structure) ->
   ``M_SSM``; structures missing from the segmentation are predicted by the model;
4. the paper's three refinement steps (:func:`kneefm.evaluation.refine_label_map`) -> ``M_R``.
   With ``fill_missing=True`` a structure absent from ``M_S`` is taken from ``M_SSM``.

Shapes: label maps (X, Y, Z) int, affine (4, 4); mesh verts (m_S, 3) mm; fitted points (n, 3).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from kneefm.errors import KneeFMError
from kneefm.evaluation import refine_label_map, voxelize_structures
from kneefm.geometry.mesh_ops import boundary_loops
from kneefm.geometry.meshing import MeshingParams, mask_to_mesh
from kneefm.ssm.fitting import fit_pose_and_shape
from kneefm.ssm.model import ShapeModel


@dataclass
class StructureFit:
    points: np.ndarray                 # (n, 3) fitted instance in the target (world) frame
    b: np.ndarray                      # (c,)
    rotation: np.ndarray               # (3, 3): world = model @ R.T + t
    translation: np.ndarray            # (3,)
    observed: tuple[str, ...]
    history: list[float] = field(default_factory=list)   # symmetric mean closest-point distance (mm)
    n_iter: int = 0
    converged: bool = False
    seconds: float = 0.0


@dataclass
class SegRegResult:
    fit: StructureFit
    model_labels: np.ndarray           # M_SSM, uint8 (X, Y, Z)
    refined_labels: np.ndarray         # M_R, uint8 (X, Y, Z)
    skipped: dict[str, str]            # structure -> why it was not meshed


def segmentation_meshes(labels: np.ndarray, affine: np.ndarray, label_values: dict[str, int],
                        params: MeshingParams | None = None) -> tuple[dict, dict[str, str]]:
    """Mesh each structure of a label map; absent / unmeshable structures are skipped.

    Returns ``({structure: (verts (m, 3), faces (f, 3))}, {structure: reason})``.
    """
    meshes, skipped = {}, {}
    for s, v in label_values.items():
        mask = np.asarray(labels) == v
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                meshes[s] = mask_to_mesh(mask, affine, params, structure=s)
        except KneeFMError as exc:
            skipped[s] = str(exc)
    return meshes, skipped


def model_rim(model: ShapeModel) -> np.ndarray:
    """(n,) bool: the model's vertices on the boundary of an open structure (a bone cut to the
    images' common field of view, ``shape.common_fov_margin_mm``); all False for closed ones."""
    rim = np.zeros(model.n_points, dtype=bool)
    for s, faces in model.faces.items():
        if s in model.slices and len(faces):
            for loop in boundary_loops(faces):
                rim[model.slices[s].start + loop] = True
    return rim


def fit_structures(model: ShapeModel, meshes: dict, reg_weight: float = 0.0, form: str = "map",
                   n_modes: int | None = None, max_iter: int = 50, tol: float = 1e-5) -> StructureFit:
    """Pose + shape fit to unregistered per-structure point clouds (module docstring, step 2):
    :func:`kneefm.ssm.fitting.fit_pose_and_shape` with one target per structure.

    ``meshes``: ``{structure: verts (m, 3)}`` or ``{structure: (verts, faces)}``; structures not in
    the model are ignored; at least one must be.
    """
    t0 = time.perf_counter()
    targets = {s: m[0] if isinstance(m, tuple) else m for s, m in meshes.items()}
    fit = fit_pose_and_shape(model, targets, reg_weight=reg_weight, form=form, n_modes=n_modes,
                             max_iter=max_iter, tol=tol, rim=model_rim(model))
    return StructureFit(fit.points, fit.b, fit.rotation, fit.translation, fit.observed, fit.history, fit.n_iter,
                        fit.converged, time.perf_counter() - t0)


def regularise_segmentation(model: ShapeModel, labels: np.ndarray, affine: np.ndarray,
                            label_values: dict[str, int], reg_weight: float = 0.0, form: str = "map",
                            meshing: MeshingParams | None = None, meshes: dict | None = None,
                            fill_missing: bool = True, percentile: float = 95.0,
                            max_iter: int = 50) -> SegRegResult:
    """Steps 1-4 of the module docstring for one segmentation label map.

    ``model.faces`` must hold the template faces of every model structure. ``meshes`` may be
    passed to reuse meshes of the segmentation across several models.
    """
    labels = np.asarray(labels)
    if labels.ndim != 3:
        raise KneeFMError(f"segmentation must be a 3-D label map, got shape {labels.shape}")
    missing_faces = [s for s in model.structures if s not in model.faces]
    if missing_faces:
        raise KneeFMError(f"model has no template faces for {missing_faces}: build it with faces=")
    values = {s: v for s, v in label_values.items() if s in model.slices}
    skipped = {}
    if meshes is None:
        meshes, skipped = segmentation_meshes(labels, affine, values, meshing)
    fit = fit_structures(model, meshes, reg_weight, form, max_iter=max_iter)
    parts = model.split(fit.points)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        model_labels = voxelize_structures({s: (parts[s], model.faces[s]) for s in values},
                                           labels.shape, affine, values)
        refined = refine_label_map(labels, model_labels, affine, values, percentile=percentile)
    if fill_missing:
        for s, v in values.items():
            if not (labels == v).any():
                refined[(model_labels == v) & (refined == 0)] = v
    return SegRegResult(fit, model_labels, refined, skipped)


__all__ = ["StructureFit", "SegRegResult", "segmentation_meshes", "fit_structures", "regularise_segmentation"]
