"""Small mesh utilities: edges, face areas and normals, vertex normals, connected components."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


def mesh_edges(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges ``(e, 2)`` (i < j) of a triangle mesh ``faces (f, 3)``, sorted
    lexicographically (as ``np.unique(..., axis=0)``), in the dtype of ``faces``.

    Each edge is encoded as the scalar ``i * n + j`` (``n = max index + 1``) and the unique keys
    of that 1-D array decoded: the same rows in the same order as a row-wise ``np.unique``, about
    ten times faster (a row-wise unique sorts a structured view).
    """
    faces = np.asarray(faces)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=0)
    e = np.sort(e, axis=1)
    if len(e) == 0:
        return e
    n = np.int64(e.max()) + 1
    key = np.unique(e[:, 0].astype(np.int64) * n + e[:, 1])
    return np.stack([key // n, key % n], axis=1).astype(faces.dtype, copy=False)


def face_normals_and_areas(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals ``(f, 3)`` (right-hand rule) and face areas ``(f,)``."""
    cross = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    norm = np.linalg.norm(cross, axis=1)
    return cross / np.maximum(norm, 1e-300)[:, None], 0.5 * norm


def vertex_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals ``(n, 3)``."""
    fn, fa = face_normals_and_areas(verts, faces)
    vn = np.zeros_like(verts)
    for c in range(3):
        np.add.at(vn, faces[:, c], fn * fa[:, None])
    return vn / np.maximum(np.linalg.norm(vn, axis=1), 1e-300)[:, None]


def signed_volume(verts: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume by the divergence theorem; positive when faces are oriented outward."""
    v0, v1, v2 = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    return float(np.einsum("ij,ij->i", v0, np.cross(v1, v2)).sum() / 6.0)


def vertex_adjacency(n_verts: int, faces: np.ndarray) -> sp.csr_matrix:
    """Symmetric 0/1 vertex adjacency ``(n, n)`` of a triangle mesh."""
    e = mesh_edges(faces)
    a = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_verts, n_verts))
    return (a + a.T).tocsr()


def vertex_components(n_verts: int, faces: np.ndarray) -> tuple[int, np.ndarray]:
    """Number of connected components and the component label of each vertex.

    The graph is built from the three edges of every face as they are (an edge shared by two
    faces is listed twice, and summed by the sparse matrix): the same sparsity pattern as
    :func:`vertex_adjacency`, hence the same labels, without sorting the edges first.
    """
    faces = np.asarray(faces)
    rows = faces.ravel()
    cols = faces[:, [1, 2, 0]].ravel()
    graph = sp.csr_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n_verts, n_verts))
    return connected_components(graph, directed=False)


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """The closed loops of a surface's boundary, each ``(m,)`` vertex indices in the order of the
    faces' boundary edges (a boundary edge is one directed edge ``a -> b`` of a face whose
    reverse belongs to no face). A boundary vertex with several outgoing boundary edges (two
    holes meeting at a vertex) is left to whichever loop reaches it first; every boundary edge
    is used once."""
    faces = np.asarray(faces, dtype=np.int64)
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    n = int(faces.max()) + 1 if len(faces) else 0
    keys = directed[:, 0] * n + directed[:, 1]
    reverse = directed[:, 1] * n + directed[:, 0]
    boundary = directed[~np.isin(keys, reverse)]
    following: dict[int, list[int]] = {}
    for a, b in boundary.tolist():
        following.setdefault(a, []).append(b)
    loops = []
    while following:
        start = next(iter(following))
        loop, v = [start], start
        while True:
            nxt = following[v].pop()
            if not following[v]:
                del following[v]
            if nxt == start or nxt not in following:
                break
            loop.append(nxt)
            v = nxt
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def close_boundary_loops(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Every boundary loop closed by a fan of triangles to a new vertex at the loop's centroid,
    oriented like the surface (each cap triangle runs its boundary edge the other way). A planar
    cut (a bone cut to a field of view) gets a flat cap; a closed surface is returned as is.

    Shapes: verts (n, 3), faces (f, 3) -> verts (n + loops, 3), faces (f + boundary edges, 3), loops.
    """
    verts = np.asarray(verts, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    loops = boundary_loops(faces)
    if not loops:
        return verts, faces, 0
    centres = np.stack([verts[loop].mean(axis=0) for loop in loops])
    caps = []
    for i, loop in enumerate(loops):
        c = len(verts) + i
        caps.append(np.stack([np.roll(loop, -1), loop, np.full(len(loop), c)], axis=1))
    return np.vstack([verts, centres]), np.vstack([faces, *caps]), len(loops)


def boundary_planes(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The least-squares plane of every boundary loop: its centroid and unit normal, the normal
    turned away from the surface's centroid (out of the cut: for a bone cut to a field of view,
    towards the part of the bone that was cut off).

    Shapes: verts (n, 3), faces (f, 3) -> centres (l, 3), normals (l, 3); (0, 3) each when closed.
    """
    verts = np.asarray(verts, dtype=np.float64)
    centres, normals = [], []
    middle = verts.mean(axis=0)
    for loop in boundary_loops(faces):
        ring = verts[loop]
        c = ring.mean(axis=0)
        n = np.linalg.svd(ring - c, full_matrices=False)[2][-1]
        centres.append(c)
        normals.append(n if n @ (c - middle) >= 0 else -n)
    return np.reshape(centres, (-1, 3)), np.reshape(normals, (-1, 3))
