import numpy as np
import pytest

from kneefm.geometry.build import make_shape
from kneefm.geometry.laplacian import cotangent_laplacian, eigenpairs, lumped_mass
from kneefm.errors import KneeFMError
from tests.helpers.meshes import icosphere


def test_sphere_spectrum_approaches_l_l_plus_1_with_multiplicities():
    r = 2.0
    verts, faces = icosphere(5, radius=r)  # 10242 vertices
    shape = make_shape(verts, faces, k=36)
    expected = np.concatenate([[l * (l + 1) / r ** 2] * (2 * l + 1) for l in range(6)])  # 36 values
    np.testing.assert_allclose(shape.evals[0], 0.0, atol=1e-8)
    np.testing.assert_allclose(shape.evals[1:], expected[1:], rtol=5e-3)
    # multiplicities: the gap inside an eigenspace is far smaller than between eigenspaces
    for l in range(1, 6):
        block = shape.evals[l * l:(l + 1) ** 2]
        assert np.ptp(block) < 0.02 * (2 * (l + 1) / r ** 2)


def test_eigenvectors_are_mass_orthonormal(sphere_mesh):
    shape = make_shape(*sphere_mesh, k=20)
    gram = shape.evecs.T @ (shape.vertex_areas[:, None] * shape.evecs)
    np.testing.assert_allclose(gram, np.eye(20), atol=1e-10)
    np.testing.assert_allclose(shape.area, 4 * np.pi, rtol=5e-3)


def test_cotangent_matrix_against_brute_force_on_small_mesh():
    verts, faces = icosphere(1)
    rng = np.random.default_rng(0)
    verts = verts + 0.05 * rng.standard_normal(verts.shape)
    W = cotangent_laplacian(verts, faces).toarray()
    ref = np.zeros_like(W)
    for f in faces:
        for c in range(3):
            i, j, o = f[c], f[(c + 1) % 3], f[(c + 2) % 3]
            u, v = verts[i] - verts[o], verts[j] - verts[o]
            cot = np.dot(u, v) / np.linalg.norm(np.cross(u, v))
            ref[i, j] -= cot / 2
            ref[j, i] -= cot / 2
    ref[np.diag_indices_from(ref)] = -ref.sum(1)
    np.testing.assert_allclose(W, ref, atol=1e-12)
    np.testing.assert_allclose(W, W.T)
    assert np.linalg.eigvalsh(W).min() > -1e-10
    mass = lumped_mass(verts, faces)
    tri = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    np.testing.assert_allclose(mass.sum(), 0.5 * np.linalg.norm(tri, axis=1).sum())


def test_disconnected_mesh_is_refused_with_clear_message():
    v1, f1 = icosphere(2)
    verts = np.concatenate([v1, v1 + 5.0])
    faces = np.concatenate([f1, f1 + len(v1)])
    with pytest.raises(KneeFMError, match="2 connected components"):
        make_shape(verts, faces, k=10, structure="FC")
    shape = make_shape(verts, faces, k=10, allow_disconnected=True)
    assert np.sum(shape.evals < 1e-8) == 2  # one zero eigenvalue per component


def test_inverted_faces_are_reoriented_outward(sphere_mesh):
    verts, faces = sphere_mesh
    shape = make_shape(verts, faces[:, ::-1], k=5)
    assert np.mean(np.einsum("ij,ij->i", shape.normals, verts)) > 0.99


def test_eigenpairs_rejects_bad_k():
    verts, faces = icosphere(1)
    W = cotangent_laplacian(verts, faces)
    with pytest.raises(ValueError, match="k="):
        eigenpairs(W, lumped_mass(verts, faces), k=len(verts))


def _sign_fixed(evecs):
    idx = np.argmax(np.abs(evecs), axis=0)
    return evecs * np.sign(evecs[idx, np.arange(evecs.shape[1])])


def test_sparse_shift_invert_matches_dense_generalised_eigh():
    """The sparse path (n > 600: standard form, symmetric LU) against scipy's dense
    ``eigh(W, M)`` on a perturbed sphere whose eigenvalues are all distinct."""
    import scipy.linalg as sla

    verts, faces = icosphere(3)  # 642 vertices: the sparse path
    verts = verts * (1 + 0.05 * np.random.default_rng(0).standard_normal((len(verts), 1)))
    W, m = cotangent_laplacian(verts, faces), lumped_mass(verts, faces)
    evals, evecs = eigenpairs(W, m, k=20)
    ref_vals, ref_vecs = sla.eigh(W.toarray(), np.diag(m), subset_by_index=(0, 19))
    assert np.diff(ref_vals).min() > 1e-3 * ref_vals[-1]  # distinct: eigenvectors are unique up to sign
    np.testing.assert_allclose(evals[0], 0.0, atol=1e-10)
    np.testing.assert_allclose(evals[1:], ref_vals[1:], rtol=1e-10)
    np.testing.assert_allclose(evecs, _sign_fixed(ref_vecs), atol=1e-8 * np.abs(ref_vecs).max())
    np.testing.assert_allclose(evecs.T @ (m[:, None] * evecs), np.eye(20), atol=1e-10)
    again = eigenpairs(W, m, k=20)  # deterministic (fixed start vector)
    np.testing.assert_array_equal(again[0], evals)
    np.testing.assert_array_equal(again[1], evecs)


def test_sphere_eigenspaces_are_the_spherical_harmonics():
    """On the unit sphere the eigenspace of l(l+1) is spanned by the degree-l harmonics: x, y, z
    (l = 1) and xy, yz, zx, x^2 - y^2, 3 z^2 - 1 (l = 2) lie in the span of eigenvectors 1-3 / 4-8."""
    verts, faces = icosphere(4)
    shape = make_shape(verts, faces, k=9)
    x, y, z = verts.T
    m = shape.vertex_areas
    for block, funcs in ((slice(1, 4), [x, y, z]),
                         (slice(4, 9), [x * y, y * z, z * x, x ** 2 - y ** 2, 3 * z ** 2 - 1])):
        phi = shape.evecs[:, block]
        for g in funcs:
            g = g - np.sum(m * g) / m.sum()
            residual = g - phi @ (phi.T @ (m * g))
            assert np.sqrt(np.sum(m * residual ** 2) / np.sum(m * g ** 2)) < 0.01
