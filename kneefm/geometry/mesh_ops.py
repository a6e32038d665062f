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
