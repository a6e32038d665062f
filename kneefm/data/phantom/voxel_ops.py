"""Small voxel-grid helpers of the simulated automatic segmentation (:mod:`.autoseg`).

Conventions: masks and label maps are ``(X, Y, Z)`` arrays; voxel indices are integer
``(3,)`` arrays; ``spacing`` is the ``(3,)`` voxel size in mm; a "box" is a tuple of three
slices into the full grid.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

CUBE = np.ones((3, 3, 3), bool)        # 26-neighbourhood structuring element


def ball(labels_shape, center, radius_mm: float, spacing):
    """Slices of the ball's bounding box and the ball mask inside it.

    The ball is ``{v : sum_a ((v_a - c_a) s_a)^2 <= r^2}`` (``s`` = spacing, mm), clipped to the
    grid. Returns ``(box, mask)`` with ``mask`` of the box's shape.
    """
    r = np.ceil(radius_mm / np.asarray(spacing)).astype(int)
    lo = np.maximum(np.asarray(center) - r, 0)
    hi = np.minimum(np.asarray(center) + r + 1, labels_shape)
    grids = np.ogrid[tuple(slice(a, b) for a, b in zip(lo, hi))]
    d2 = sum(((g - c) * s) ** 2 for g, c, s in zip(grids, center, spacing))
    return tuple(slice(a, b) for a, b in zip(lo, hi)), d2 <= radius_mm ** 2


def bounding_box(mask: np.ndarray):
    """Bounding box of a 3-D boolean ``mask`` as three slices ``[first, last + 1)`` (``None`` if empty).

    The same box as ``ndimage.find_objects(mask.astype(np.uint8))[0]``, from axis projections: the
    voxels of ``mask`` with ``v_0 = i`` exist iff row ``i`` of ``any(mask, axis=2).any(axis=1)`` is
    true (and likewise for axes 1 and 2), so the first / last true entry of each projection is the
    box's extent along that axis. One pass over ``mask`` (``any`` along the last axis) and one over
    its x-y box instead of find_objects' slower labelled scan and the uint8 copy.
    """
    if mask.ndim != 3:
        raise ValueError(f"bounding_box needs a 3-D mask, got shape {mask.shape}")
    plane = mask.any(axis=2)                      # (X, Y)
    xs = np.flatnonzero(plane.any(axis=1))
    if len(xs) == 0:
        return None
    ys = np.flatnonzero(plane.any(axis=0))
    zs = np.flatnonzero(mask[xs[0]:xs[-1] + 1, ys[0]:ys[-1] + 1].any(axis=(0, 1)))  # every voxel lies in the x-y box
    return tuple(slice(int(a[0]), int(a[-1]) + 1) for a in (xs, ys, zs))


def crop_box(mask: np.ndarray, pad: int = 2):
    """Bounding box of ``mask`` padded by ``pad`` voxels and clipped to the grid (``None`` if empty)."""
    box = bounding_box(mask)
    if box is None:
        return None
    return tuple(slice(max(s.start - pad, 0), min(s.stop + pad, n)) for s, n in zip(box, mask.shape))


def _shift_combine(a: np.ndarray, axis: int, dilate: bool) -> np.ndarray:
    """``out[i] = a[i-1] op a[i] op a[i+1]`` along ``axis`` (op = or / and), outside the array = False."""
    out = a.copy()
    n = a.shape[axis]
    lo = [slice(None)] * a.ndim
    hi = [slice(None)] * a.ndim
    lo[axis], hi[axis] = slice(0, n - 1), slice(1, n)
    lo, hi = tuple(lo), tuple(hi)
    if dilate:
        out[hi] |= a[lo]
        out[lo] |= a[hi]
    else:
        out[hi] &= a[lo]
        out[lo] &= a[hi]
        edge = [slice(None)] * a.ndim
        for i in (0, n - 1):      # the neighbour outside the array is False
            edge[axis] = i
            out[tuple(edge)] = False
    return out


def cube_dilate(mask: np.ndarray, iterations: int = 1) -> np.ndarray:
    """``ndimage.binary_dilation(mask, CUBE, iterations=iterations)`` (26-neighbourhood, outside = False).

    The 3x3x3 cube is the product of three 3-element segments, so ``max`` over it is the ``max``
    along axis 0 of the ``max`` along axis 1 of the ``max`` along axis 2; a value outside the array
    is False in every pass as in the direct form (the padded array is zero outside the grid, and so
    is every partial result). Exact boolean logic: identical output, a few shifted ``|`` per axis.
    """
    out = np.asarray(mask, bool)
    for _ in range(iterations):
        for axis in range(out.ndim):
            out = _shift_combine(out, axis, dilate=True)
    return out


def cube_erode(mask: np.ndarray) -> np.ndarray:
    """``ndimage.binary_erosion(mask, CUBE)`` (``border_value=0``: voxels on the array's faces are
    eroded), separably as :func:`cube_dilate` with ``min`` / ``&``."""
    out = np.asarray(mask, bool)
    for axis in range(out.ndim):
        out = _shift_combine(out, axis, dilate=False)
    return out


def box_origin(box) -> np.ndarray:
    """Index ``(3,)`` of a box's first voxel in the full grid."""
    return np.array([b.start for b in box])


def random_voxel(rng: np.random.Generator, mask: np.ndarray):
    """Index ``(3,)`` of one voxel of ``mask`` drawn uniformly (one ``rng.integers`` draw), or ``None``."""
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return None
    return np.array(np.unravel_index(idx[rng.integers(len(idx))], mask.shape))


def distance_mm(mask: np.ndarray, spacing) -> np.ndarray:
    """Euclidean distance (mm) of every voxel to the nearest voxel of ``mask`` (0 inside it)."""
    return ndimage.distance_transform_edt(~mask, sampling=spacing)
