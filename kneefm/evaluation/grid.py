"""Image-grid geometry shared by the evaluation tools: affines, voxel centres in world mm.

A grid of shape ``(X, Y, Z)`` is placed in the world by a ``(4, 4)`` affine: the centre of
voxel ``(i, j, k)`` lies at ``affine @ [i, j, k, 1]`` (millimetres). Evaluation functions take
either the full ``affine`` (any rotation, shear, anisotropic spacing) or a ``spacing`` ``(3,)``,
which stands for the axis-aligned affine ``diag(spacing, 1)``.
"""

from __future__ import annotations

import numpy as np

from kneefm.errors import KneeFMError


def resolve_affine(affine: np.ndarray | None = None, spacing=None) -> np.ndarray:
    """The ``(4, 4)`` float64 voxel-to-world affine from exactly one of ``affine`` / ``spacing``.

    ``spacing`` ``(3,)`` (mm, positive) means ``diag(sx, sy, sz, 1)``; with neither given the
    grid is taken as 1 mm isotropic. Raises :class:`KneeFMError` for a malformed, non-finite or
    singular affine, or for non-positive spacing.
    """
    if affine is not None and spacing is not None:
        raise KneeFMError("give either affine or spacing, not both")
    if affine is None:
        sp = np.ones(3) if spacing is None else np.asarray(spacing, dtype=np.float64).reshape(-1)
        if sp.shape != (3,) or not np.all(np.isfinite(sp)) or np.any(sp <= 0):
            raise KneeFMError(f"spacing must be 3 positive finite numbers (mm), got {spacing!r}")
        return np.diag(np.append(sp, 1.0))
    a = np.asarray(affine, dtype=np.float64)
    if a.shape != (4, 4):
        raise KneeFMError(f"affine must have shape (4, 4), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise KneeFMError("affine contains NaN or inf")
    if not np.allclose(a[3], [0, 0, 0, 1]):
        raise KneeFMError(f"affine's last row must be [0, 0, 0, 1], got {a[3].tolist()}")
    if abs(np.linalg.det(a[:3, :3])) < 1e-12:
        raise KneeFMError("affine is singular (its 3x3 part has zero determinant)")
    return a


def voxel_to_world(index: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """World coordinates ``(m, 3)`` mm of voxel indices ``index (m, 3)`` (integer or fractional)."""
    index = np.asarray(index, dtype=np.float64)
    return index @ affine[:3, :3].T + affine[:3, 3]


def world_to_voxel(points: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """Fractional voxel indices ``(m, 3)`` of world points ``points (m, 3)`` mm."""
    inv = np.linalg.inv(affine)
    return np.asarray(points, dtype=np.float64) @ inv[:3, :3].T + inv[:3, 3]


def check_mask(mask, name: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """``mask`` as a 3-D bool array; raises :class:`KneeFMError` naming ``name`` otherwise."""
    m = np.asarray(mask)
    if m.ndim != 3:
        raise KneeFMError(f"{name} must be a 3-D mask, got {m.ndim} dimensions (shape {m.shape})")
    if shape is not None and m.shape != tuple(shape):
        raise KneeFMError(f"{name} has shape {m.shape}, expected {tuple(shape)}")
    if m.dtype != bool:
        if not np.issubdtype(m.dtype, np.number):
            raise KneeFMError(f"{name} must be boolean or numeric, got dtype {m.dtype}")
        m = m != 0
    return m


def bounding_box(mask: np.ndarray, pad: int = 0) -> tuple[slice, ...] | None:
    """Slices of the smallest box holding every ``True`` voxel, grown by ``pad`` and clipped
    to the grid; ``None`` for an empty mask."""
    out = []
    for ax in range(mask.ndim):
        hit = np.flatnonzero(np.any(mask, axis=tuple(a for a in range(mask.ndim) if a != ax)))
        if hit.size == 0:
            return None
        out.append(slice(max(int(hit[0]) - pad, 0), min(int(hit[-1]) + 1 + pad, mask.shape[ax])))
    return tuple(out)
