"""The knee's anchor points: a sample of its bone surfaces that moves with the scan.

A correspondence must not change when the same knee is scanned (or its affine written) in another
orientation. The rigid alignment that every matcher starts from therefore cannot start from the
scanner frame (the identity rotation): it starts from the alignment of the two *knees*, the femur
and tibia surfaces of template and subject together (:mod:`kneefm.correspondence.knee_frame`).
Those two long bones, seen together, fix a frame well (the femoral condyles against the tibial
plateau, both shafts): far better than a tibial cartilage plate alone, whose in-plane rotations fit
about equally well.

This module gives the points of that frame. Per subject: marching cubes of the FB and the TB mask
on every ``step``-th voxel, ~1.8 mm apart (a frame needs no fine mesh; on the phantom's 0.6 x 0.6 x
0.7 mm maps ``step=3``, ~70 ms for both bones with the sample), the largest connected surface of each (as the meshes keep; an island of a segmentation would
otherwise be where a farthest-point sample goes first), in world mm, then a farthest-point sample of ``n_points`` of them
(:func:`kneefm.geometry.sampling.farthest_point_indices`, keyed on geometry). A rigid motion of the
scan moves the surface with it exactly (voxels kept, affine moved) or within about a voxel (a
resampled scan), as it does the meshes; the sample may pick other points among near-ties (the
distances on a voxel surface tie exactly, and a tie is broken by position along a fixed
direction), so the anchor of a rotated scan is the same surface sampled slightly differently,
and the knees' alignment it gives moves with the scan to well under a micrometre (tests).
"""

from __future__ import annotations

import numpy as np

from kneefm.errors import KneeFMError
from kneefm.geometry.sampling import farthest_point_indices

#: the structures whose surfaces make the knee's frame
ANCHOR_STRUCTURES = ("FB", "TB")
#: points in a subject's anchor sample
ANCHOR_N_POINTS = 1500
#: grid spacing (mm) the bone surfaces are marched at: a frame needs no finer surface
ANCHOR_SPACING_MM = 1.8


def anchor_points_from_masks(masks, affine: np.ndarray, n_points: int = ANCHOR_N_POINTS,
                             spacing_mm: float = ANCHOR_SPACING_MM) -> np.ndarray:
    """Farthest-point sample ``(min(n_points, m), 3)`` of the marching-cubes vertices of every mask,
    marched on every ``step = max(1, floor(spacing_mm / smallest voxel size))``-th voxel.

    Shapes: masks: sequence of (X, Y, Z) bool arrays on one grid; affine (4, 4) voxel -> world mm.
    """
    from kneefm.geometry.meshing import crop_to_mask, largest_component
    from skimage.measure import marching_cubes

    affine = np.asarray(affine, dtype=np.float64)
    step = max(1, int(np.floor(spacing_mm / float(np.linalg.norm(affine[:3, :3], axis=0).min()))))
    parts = []
    for mask in masks:
        mask = np.asarray(mask, dtype=bool)
        if not mask.any():
            raise KneeFMError("an anchor bone's mask is empty: the knee frame needs both FB and TB")
        cropped, offset = crop_to_mask(mask, margin=step + 1)
        field = np.pad(cropped.astype(np.float32), step)
        verts_idx, faces = marching_cubes(field, level=0.5, step_size=int(step))[:2]
        verts_idx = largest_component(verts_idx, faces.astype(np.int64))[0]   # islands: not the bone
        parts.append((verts_idx - step + offset) @ affine[:3, :3].T + affine[:3, 3])
    return sample_anchor_points(np.concatenate(parts), n_points)


def anchor_points_from_surfaces(surfaces, n_points: int = ANCHOR_N_POINTS) -> np.ndarray:
    """The same sample from given surfaces: ``surfaces`` a sequence of ``(verts (n, 3), faces)``."""
    return sample_anchor_points(np.concatenate([np.asarray(v, dtype=np.float64) for v, _ in surfaces]), n_points)


def sample_anchor_points(points: np.ndarray, n_points: int) -> np.ndarray:
    """Farthest-point sample of ``n_points`` rows of ``points`` (m, 3), keyed on geometry."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 4 or not np.all(np.isfinite(points)):
        raise KneeFMError(f"anchor points: expected (m >= 4, 3) finite points, got shape {points.shape}")
    return points[farthest_point_indices(points, int(n_points))]
