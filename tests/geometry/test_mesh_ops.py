import numpy as np

from kneefm.geometry.mesh_ops import mesh_edges, vertex_components
from tests.helpers.meshes import icosphere


def _edges_reference(faces):
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=0)
    return np.unique(np.sort(e, axis=1), axis=0)


def test_mesh_edges_equal_row_wise_unique_in_order_and_dtype():
    rng = np.random.default_rng(0)
    for faces in (icosphere(2)[1], rng.integers(0, 40, (500, 3)), rng.integers(0, 40, (500, 3)).astype(np.int32),
                  np.array([[5, 9, 2]])):
        edges = mesh_edges(faces)
        ref = _edges_reference(faces)
        assert edges.dtype == ref.dtype
        np.testing.assert_array_equal(edges, ref)
    v, f = icosphere(2)
    assert len(mesh_edges(f)) == 3 * len(f) // 2  # closed mesh: E = 3F / 2
    assert mesh_edges(np.zeros((0, 3), np.int64)).shape == (0, 2)


def test_vertex_components_of_two_spheres():
    v, f = icosphere(2)
    n, labels = vertex_components(2 * len(v), np.concatenate([f, f + len(v)]))
    assert n == 2 and np.all(labels[: len(v)] == labels[0]) and np.all(labels[len(v):] != labels[0])


def test_vertex_components_equal_those_of_the_adjacency_matrix():
    """Labels from the face-edge graph (duplicate edges summed) equal those of the 0/1 adjacency,
    isolated vertices (unreferenced by any face) included."""
    from scipy.sparse.csgraph import connected_components

    from kneefm.geometry.mesh_ops import vertex_adjacency

    v, f = icosphere(1)
    rng = np.random.default_rng(3)
    faces = np.concatenate([f, f + len(v), rng.integers(2 * len(v), 2 * len(v) + 30, (8, 3))])
    faces = faces[rng.permutation(len(faces))][5:]  # drop a few faces: holes, islands
    n = 2 * len(v) + 40                             # and ten vertices no face uses
    ref = connected_components(vertex_adjacency(n, faces), directed=False)
    got = vertex_components(n, faces)
    assert got[0] == ref[0] >= 12
    np.testing.assert_array_equal(got[1], ref[1])
