"""Score a surface mesh (world mm) against a reference mask on the reference's grid.

The mesh is voxelised by ray parity (:func:`kneefm.evaluation.voxelize_mesh`); Dice, Hausdorff,
HD95 and ASSD follow :mod:`kneefm.evaluation` (voxel centres in world mm through the affine).

Shapes: verts (n, 3) mm, faces (f, 3) int, reference bool (X, Y, Z), affine (4, 4).
"""

from __future__ import annotations

import warnings

import numpy as np

from kneefm.evaluation import dice, surface_distance_metrics, voxelize_mesh
from kneefm.evaluation.surface_metrics import EmptyMaskWarning


def mask_scores(pred: np.ndarray, reference: np.ndarray, affine: np.ndarray) -> dict[str, float]:
    """``{"dice", "hausdorff", "hd95", "assd"}`` of two masks (distances inf if one is empty)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EmptyMaskWarning)
        sd = surface_distance_metrics(pred, reference, affine)
    return {"dice": float(dice(pred, reference)), "hausdorff": sd.hausdorff, "hd95": sd.hd95, "assd": sd.assd}


def mesh_scores(verts: np.ndarray, faces: np.ndarray, reference: np.ndarray, affine: np.ndarray,
                name: str = "mesh") -> dict[str, float]:
    """Voxelise the mesh on the reference grid and score it (see :func:`mask_scores`)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # open template meshes: parity still usable
        pred = voxelize_mesh(verts, faces, reference.shape, affine, name=name)
    return mask_scores(pred, reference, affine)


__all__ = ["mask_scores", "mesh_scores"]
