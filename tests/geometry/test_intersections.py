"""The linear-time self-intersection test against Open3D's all-pairs one (the reference)."""

import numpy as np
import open3d as o3d
import pytest

from kneefm.geometry.intersections import (FALSE, TRUE, UNDECIDED, _open3d_pair_intersects, aabb_overlap_pairs,
                                           classify_pairs, self_intersecting)
from kneefm.geometry.meshing import mesh_quality
from tests.helpers.meshes import bumpy_surface, decimate, icosphere


def _open3d(verts, faces) -> bool:
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(verts, np.float64)),
                                     o3d.utility.Vector3iVector(np.asarray(faces, np.int32)))
    return bool(mesh.is_self_intersecting())


def _brute_force_pairs(verts, faces):
    tri = verts[faces]
    lo, hi = tri.min(1), tri.max(1)
    ok = np.all((lo[:, None] <= hi[None]) & (lo[None] <= hi[:, None]), axis=2)
    a, b = np.nonzero(np.triu(ok, 1))
    return a, b


def test_aabb_pairs_equal_brute_force_with_mixed_triangle_sizes():
    rng = np.random.default_rng(0)
    centres = rng.uniform(0, 20, (600, 1, 3))
    sizes = np.where(rng.random(600) < 0.03, 15.0, rng.uniform(0.2, 2.0, 600))[:, None, None]  # a few huge ones
    verts = (centres + sizes * rng.standard_normal((600, 3, 3))).reshape(-1, 3)
    faces = np.arange(1800).reshape(600, 3)
    a, b = aabb_overlap_pairs(verts, faces)
    ra, rb = _brute_force_pairs(verts, faces)
    assert len(a) == len(ra) > 600
    np.testing.assert_array_equal(a, ra)
    np.testing.assert_array_equal(b, rb)
    # a closed mesh: every pair of triangles sharing an edge has overlapping boxes
    v, f = icosphere(3)
    a, b = aabb_overlap_pairs(v, f)
    ra, rb = _brute_force_pairs(v, f)
    np.testing.assert_array_equal(a, ra)
    np.testing.assert_array_equal(b, rb)


def test_classified_pairs_never_contradict_open3d():
    rng = np.random.default_rng(1)
    m = 4000
    P = rng.standard_normal((m, 3, 3))
    Q = 0.7 * rng.standard_normal((m, 3, 3)) + 0.5 * rng.standard_normal((m, 1, 3))
    P[:500, :, 2] = Q[:500, :, 2] = 0.0                          # exactly coplanar pairs
    Q[500:700] = P[500:700] + 1e-8 * rng.standard_normal((200, 3, 3))  # nearly identical (touching)
    Q[700:900, 0] = P[700:900, 0] + 1e-9                        # sharing a point up to round-off
    verdict = classify_pairs(P, Q)
    reference = np.array([_open3d_pair_intersects(P[i], Q[i]) for i in range(m)])
    assert not np.any((verdict == FALSE) & reference)
    assert not np.any((verdict == TRUE) & ~reference)
    # the vectorised test decides almost every generic pair itself
    generic = slice(900, m)
    assert np.mean(verdict[generic] == UNDECIDED) < 0.01
    assert 0.1 < reference[generic].mean() < 0.9  # both answers occur
    # and the coplanar pairs that are apart in their plane
    assert np.sum(verdict[:500] == FALSE) > 100


def _two_spheres(offset):
    v, f = icosphere(3)
    return np.concatenate([v, v + offset]), np.concatenate([f, f + len(v)])


def _flat_grid(n=12):
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float), indexing="ij")
    verts = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return verts, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def _meshes():
    sphere = icosphere(3)
    yield "sphere", sphere, False
    yield "disjoint spheres", _two_spheres([2.5, 0, 0]), False
    yield "interpenetrating spheres", _two_spheres([1.0, 0.3, 0.1]), True
    v, f = sphere
    poked = v.copy()
    poked[0] = -1.3 * v[0]  # one vertex pushed through the far side
    yield "poked sphere", (poked, f), True
    grid = _flat_grid()
    yield "flat grid (coplanar neighbours)", grid, False
    v, f = grid
    extra = np.array([[3.2, 3.3, 0.0], [5.1, 3.4, 0.0], [4.0, 5.2, 0.0]])  # lies in the grid's plane
    yield "coplanar overlap", (np.concatenate([v, extra]), np.concatenate([f, [[len(v), len(v) + 1, len(v) + 2]]])), True
    yield "bumpy surface decimated", decimate(*bumpy_surface(30), 1500), False
    for seed, noise in enumerate((0.02, 0.05, 0.08, 0.12)):
        noisy = sphere[0] + noise * np.random.default_rng(seed).standard_normal(sphere[0].shape)
        yield f"noisy sphere {noise}", (noisy, sphere[1]), None  # None: whatever Open3D says


@pytest.mark.parametrize("name,mesh,expected", list(_meshes()), ids=[m[0] for m in _meshes()])
def test_self_intersecting_equals_open3d(name, mesh, expected):
    verts, faces = mesh
    reference = _open3d(verts, faces)
    if expected is not None:
        assert reference is expected  # the constructed case is what it claims to be
    assert self_intersecting(verts, faces) is reference
    q = mesh_quality(verts, faces)
    o3 = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts), o3d.utility.Vector3iVector(faces))
    assert q["self_intersecting"] is reference
    assert q["watertight"] is bool(o3.is_watertight())


def test_noisy_spheres_cover_both_answers():
    """The noisy spheres above are a real test: some of them intersect themselves, some do not."""
    answers = {m[0]: _open3d(*m[1]) for m in _meshes() if m[0].startswith("noisy")}
    assert any(answers.values()) and not all(answers.values())
