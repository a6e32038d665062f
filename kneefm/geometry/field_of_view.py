"""An image's field of view as half-spaces, and a surface cut to a region bounded by half-spaces.

A bone in a knee MRI is cut where the image ends: the femoral shaft at the top of the field of
view, the tibial shaft at the bottom. Where the cut falls on the bone changes from scan to scan
(pose, size, how the scan was planned), so a template vertex on its shaft may have no
counterpart on a subject whose image ends lower. :mod:`kneefm.correspondence.common_extent` cuts every
bone to the part that all images of a cohort hold; this module gives it the geometry.

**The box.** Voxel centres have indices ``0 .. n_a - 1`` along each axis ``a``; a label map's
mask covers the cells ``[-0.5, n_a - 0.5]``. With the affine ``x = A v + t`` the index of a
world point is ``v = G (x - t)``, ``G = A^-1``; the face ``v_a = c`` is the plane with unit normal
``g_a / |g_a|`` (``g_a`` the a-th row of ``G``), and the signed distance of ``x`` inside it is
``(c - g_a . (x - t)) / |g_a|`` mm, exact for oblique and sheared grids. So the box shrunk by
``margin`` mm is the six half-spaces ``n . x <= d``:

    n = +g_a / |g_a|,  d = ( (n_a - 0.5) + g_a . t) / |g_a| - margin
    n = -g_a / |g_a|,  d = ( 0.5         - g_a . t) / |g_a| - margin

**Another frame.** A half-space ``n . y <= d`` of frame B, with ``y = R x + t`` (a rigid motion
A -> B), is ``(R^T n) . x <= d - n . t`` in frame A (:func:`halfspaces_in_source_frame`).

**A surface cut to a region** (:func:`cut_surface`): keep the vertices inside every half-space,
the faces whose three vertices are kept, then the largest connected component (the cut may leave
islands). Face orientation is kept as it was: an open surface's signed volume depends on the
origin, so it cannot re-orient it.

Shapes: affine (4, 4), image shape (3,), margin mm -> normals (6, 3), offsets (6,);
points (m, 3) -> inside (m,) bool.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kneefm.errors import KneeFMError


@dataclass(frozen=True)
class Halfspaces:
    """The region ``{x : normals @ x <= offsets}``: normals (h, 3) unit, offsets (h,) mm."""

    normals: np.ndarray
    offsets: np.ndarray

    def __post_init__(self):
        normals = np.asarray(self.normals, dtype=np.float64).reshape(-1, 3)
        offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1)
        if len(normals) != len(offsets):
            raise ValueError(f"{len(normals)} normals and {len(offsets)} offsets")
        object.__setattr__(self, "normals", normals)
        object.__setattr__(self, "offsets", offsets)

    def depth(self, points: np.ndarray) -> np.ndarray:
        """``(m,)`` mm: how far inside the region each point is, ``min_j (d_j - n_j . x)``
        (negative outside; +inf for a region without half-spaces)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(self.offsets) == 0:
            return np.full(len(points), np.inf)
        return (self.offsets[None, :] - points @ self.normals.T).min(axis=1)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """``(m,)`` bool: inside every half-space (on a plane counts as inside)."""
        return self.depth(points) >= 0.0

    def __and__(self, other: "Halfspaces") -> "Halfspaces":
        return Halfspaces(np.concatenate([self.normals, other.normals]),
                          np.concatenate([self.offsets, other.offsets]))

    def in_source_frame(self, transform: np.ndarray) -> "Halfspaces":
        """The same region in frame A, given ``transform`` (4, 4) A -> B, this region's frame
        (module docstring)."""
        return halfspaces_in_source_frame(self, transform)

    def in_target_frame(self, transform: np.ndarray) -> "Halfspaces":
        """The same region in frame B, this region being in frame A and ``transform`` (4, 4) A -> B."""
        return halfspaces_in_source_frame(self, np.linalg.inv(np.asarray(transform, dtype=np.float64)))


def empty_region() -> Halfspaces:
    """The whole space (no half-space)."""
    return Halfspaces(np.zeros((0, 3)), np.zeros(0))


def field_of_view(affine: np.ndarray, image_shape, margin_mm: float = 0.0) -> Halfspaces:
    """The image's box of voxel cells shrunk by ``margin_mm`` (module docstring), world mm."""
    affine = np.asarray(affine, dtype=np.float64)
    n = np.asarray(image_shape, dtype=np.float64).reshape(-1)[:3]
    if affine.shape != (4, 4) or len(n) != 3 or np.any(n < 1):
        raise KneeFMError(f"a field of view needs a (4, 4) affine and a 3D image shape, got {affine.shape} and "
                          f"{tuple(np.asarray(image_shape).reshape(-1))}")
    G = np.linalg.inv(affine[:3, :3])
    t = affine[:3, 3]
    lengths = np.linalg.norm(G, axis=1)
    unit = G / lengths[:, None]
    gt = G @ t
    normals = np.concatenate([unit, -unit])
    offsets = np.concatenate([((n - 0.5) + gt) / lengths, (0.5 - gt) / lengths]) - float(margin_mm)
    return Halfspaces(normals, offsets)


def halfspaces_in_source_frame(region: Halfspaces, transform: np.ndarray) -> Halfspaces:
    """``region`` of frame B in frame A, ``transform`` (4, 4) the rigid motion A -> B."""
    T = np.asarray(transform, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    return Halfspaces(region.normals @ R, region.offsets - region.normals @ t)


def cut_surface(verts: np.ndarray, faces: np.ndarray, region: Halfspaces) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The part of a surface inside ``region`` (module docstring).

    Shapes: verts (n, 3), faces (f, 3) -> verts (n', 3), faces (f', 3) with the input's orientation,
    and ``kept (n',)`` int64, the input index of every kept vertex. Raises when nothing is left.
    """
    from kneefm.geometry.meshing import largest_component

    verts = np.asarray(verts, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    inside = region.contains(verts)
    faces = faces[inside[faces].all(axis=1)]
    if len(faces) == 0:
        raise KneeFMError("no triangle of the surface lies inside the region it is cut to")
    index = np.arange(len(verts), dtype=np.float64)[:, None]
    kept_with_index, kept_faces = largest_component(np.hstack([verts, index]), faces)
    return kept_with_index[:, :3].copy(), kept_faces, kept_with_index[:, 3].astype(np.int64)
