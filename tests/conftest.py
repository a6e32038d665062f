"""Shared fixtures: small analytic meshes and voxel masks."""

from __future__ import annotations

import numpy as np
import pytest


def icosphere(subdivisions: int = 4, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A geodesic sphere: an icosahedron subdivided ``subdivisions`` times, projected on the sphere."""
    t = (1.0 + 5 ** 0.5) / 2.0
    verts = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                      [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    faces = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                      [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                      [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    for _ in range(subdivisions):
        edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = len(verts) + np.arange(len(uniq))
        verts = np.concatenate([verts, 0.5 * (verts[uniq[:, 0]] + verts[uniq[:, 1]])])
        m = mid[inv.ravel()].reshape(3, -1).T  # midpoints of edges (01, 12, 20) per face
        a, b, c = faces.T
        faces = np.concatenate([np.stack([a, m[:, 0], m[:, 2]], 1), np.stack([b, m[:, 1], m[:, 0]], 1),
                                np.stack([c, m[:, 2], m[:, 1]], 1), m])
    verts = radius * verts / np.linalg.norm(verts, axis=1, keepdims=True)
    return verts, faces.astype(np.int64)


@pytest.fixture
def sphere_mesh():
    return icosphere(4)


def ellipsoid_mask(shape=(80, 80, 80), spacing=(1.0, 1.0, 1.0), radii=(30.0, 25.0, 20.0), centre=None):
    """Boolean voxel ellipsoid and its axis-aligned affine (voxel centre -> mm)."""
    spacing = np.asarray(spacing, float)
    centre = np.asarray(shape, float) * spacing / 2 if centre is None else np.asarray(centre, float)
    grids = np.meshgrid(*[np.arange(n) * s for n, s in zip(shape, spacing)], indexing="ij")
    r = sum(((g - c) / rad) ** 2 for g, c, rad in zip(grids, centre, radii))
    affine = np.diag([*spacing, 1.0])
    return r <= 1.0, affine
