"""Test meshes for the descriptor tests: icospheres and a smooth, non-symmetric bumpy ellipsoid."""

from __future__ import annotations

import numpy as np
import open3d as o3d


def icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere: verts (n, 3) on the unit sphere, faces (f, 3) outward."""
    m = o3d.geometry.TriangleMesh.create_icosahedron(radius=1.0).subdivide_midpoint(subdivisions)
    v = np.asarray(m.vertices, dtype=np.float64)
    return v / np.linalg.norm(v, axis=1, keepdims=True), np.asarray(m.triangles, dtype=np.int64)


def bumpy_ellipsoid(subdivisions: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """An ellipsoid (semi-axes 40, 28, 20 mm) with smooth, asymmetric bumps; no symmetry plane."""
    v, f = icosphere(subdivisions)
    x, y, z = v.T
    r = 1.0 + 0.12 * np.sin(3 * x + 1.0) * np.cos(2 * y - 0.5) + 0.08 * np.sin(4 * z + 2 * x + 0.3) + 0.05 * x * y
    return v * r[:, None] * np.array([40.0, 28.0, 20.0]), f


def decimate(verts: np.ndarray, faces: np.ndarray, n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation (Open3D) to about ``n_faces`` triangles, unreferenced vertices removed."""
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts), o3d.utility.Vector3iVector(faces))
    m = m.simplify_quadric_decimation(n_faces)
    m.remove_unreferenced_vertices()
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.triangles, dtype=np.int64)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random proper rotation (3, 3), det +1."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q
