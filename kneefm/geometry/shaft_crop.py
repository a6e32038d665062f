"""Bone shafts cut to a common length, so that every subject's femur and tibia cover the same anatomy.

Why. A knee MRI's field of view cuts the femoral and tibial shafts wherever the scan ends. The
mask then touches one face of the voxel grid and marching cubes closes it with a flat cap there,
at a level that differs between subjects: on the 60-subject phantom the femur's cap lies between
49 and 70 mm above the joint (canonical frame), the template's at 61 mm, so up to 14 % of the
template's femur vertices have no counterpart on the shortest subject's surface. A full-to-full
method (a functional map) then stretches the shaft to map cap onto cap, and the SSM models the
scan's extent as if it were shape.

What. With ``length_mm`` set, the bone is cut at that distance from its far end, along the image
axis of the field-of-view cut, before meshing:

* the cut face is the face of the voxel grid the mask reaches (within ``FACE_MARGIN`` slices)
  with the most voxels in its end slice (none: the bone lies inside the field of view and is
  left as it is);
* its axis ``a`` (an image axis) is the crop direction, and the far end is the mask's last
  occupied slice on the opposite side (the femur's distal condyles, the tibia's spines);
* voxels more than ``length_mm`` from the far end along ``a`` (slice distance x the voxel size
  along ``a``) are cleared, so the new cut is again an image plane, as the scan's own cut is.

A mask shorter than ``length_mm`` along the axis is unchanged (its cut is the scan's). The length
is a setting of the cohort, not of a subject: it should not exceed the shortest subject's extent
along the axis, or that subject keeps its shorter shaft (:func:`crop_shaft` says whether it cut;
the meshing logs the subjects it could not cut).

Shapes: mask (X, Y, Z) bool, affine (4, 4) -> mask (X, Y, Z) bool, cropped (bool).
"""

from __future__ import annotations

import numpy as np

from kneefm.errors import KneeFMError

#: a mask end this many slices or fewer from a face of the grid counts as cut by the field of view
#: (a label map may keep an empty border slice; the phantom's does)
FACE_MARGIN = 2


def _occupied(mask: np.ndarray, axis: int) -> np.ndarray:
    """Indices of the slices along ``axis`` that hold any voxel of the mask."""
    return np.flatnonzero(mask.any(axis=tuple(i for i in range(3) if i != axis)))


def fov_cut_face(mask: np.ndarray, margin: int = FACE_MARGIN) -> tuple[int, int] | None:
    """``(axis, side)`` of the field-of-view cut: of the mask's end slices that lie within
    ``margin`` slices of a face of the grid (side 0: index 0, 1: the last index), the one with the
    most voxels (a cut is a whole cross-section, a rounded end touches in a few voxels); None when
    no end is that close to the grid's faces."""
    best, count = None, 0
    for axis in range(3):
        occupied = _occupied(mask, axis)
        if len(occupied) == 0:
            continue
        for side, index in ((0, occupied[0]), (1, occupied[-1])):
            if min(index, mask.shape[axis] - 1 - index) > margin:
                continue
            n = int(np.take(mask, index, axis=axis).sum())
            if n > count:
                best, count = (axis, side), n
    return best


def crop_shaft(mask: np.ndarray, affine: np.ndarray, length_mm: float, *, path: str | None = None,
               structure: str | None = None) -> tuple[np.ndarray, bool]:
    """Clear the voxels more than ``length_mm`` from the far end along the cut axis (module docstring).

    Returns ``(mask, cropped)``: the mask (a new array when cropped) and whether anything was cut.
    """
    if not np.isfinite(length_mm) or length_mm <= 0:
        raise KneeFMError(f"shaft length must be a positive number of mm, got {length_mm}", path=path,
                          structure=structure)
    mask = np.asarray(mask, dtype=bool)
    face = fov_cut_face(mask)
    if face is None:
        return mask, False
    axis, side = face
    occupied = _occupied(mask, axis)
    far = occupied[0] if side == 1 else occupied[-1]            # the end away from the cut
    step_mm = float(np.linalg.norm(np.asarray(affine, dtype=np.float64)[:3, axis]))
    keep_slices = int(np.floor(length_mm / step_mm + 1e-9))      # slices within length_mm of `far`
    index = np.arange(mask.shape[axis])
    keep = np.abs(index - far) <= keep_slices
    if keep[occupied].all():
        return mask, False
    shape = [1, 1, 1]
    shape[axis] = -1
    return mask & keep.reshape(shape), True
