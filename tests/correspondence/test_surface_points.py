"""Surface points: projection onto triangles against brute force, the closest surface point of
Open3D against an exhaustive projection, and the precise map against the vertex map."""

import numpy as np
import pytest

from kneefm.correspondence.surface_points import (SurfacePoints, closest_points_on_surface, precise_pointmap,
                                                  project_onto_triangles, registration_quality, vertex_faces)
from tests.helpers.meshes import bumpy_surface, decimate


def _simplex_grid(n=120):
    """Barycentric weights on a fine grid of the triangle: (m, 3)."""
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    keep = u + v <= 1 + 1e-12
    u, v = u[keep], v[keep]
    return np.c_[1 - u - v, u, v]


@pytest.mark.parametrize("d", [3, 10])
def test_projection_onto_triangles_matches_brute_force(d):
    rng = np.random.default_rng(d)
    m = 200
    a, b, c, q = (rng.normal(size=(m, d)) for _ in range(4))
    q[:50] = (0.2 * a + 0.3 * b + 0.5 * c)[:50] + 1e-3 * rng.normal(size=(50, d))   # some inside
    bary, dist = project_onto_triangles(q, a, b, c)
    assert np.all(bary >= -1e-12) and np.allclose(bary.sum(1), 1.0)
    grid = _simplex_grid()
    for i in range(m):
        pts = grid @ np.stack([a[i], b[i], c[i]])
        brute = np.min(np.sum((pts - q[i]) ** 2, axis=1))
        got = np.sum((bary[i] @ np.stack([a[i], b[i], c[i]]) - q[i]) ** 2)
        assert got == pytest.approx(dist[i], abs=1e-9)
        assert got <= brute + 1e-9                       # never worse than the grid's best
        assert got >= brute - 2e-2 * (1 + brute)         # and the grid comes close to it


def test_degenerate_triangle_projects_onto_its_segment():
    a, b, c = np.array([[0.0, 0, 0]]), np.array([[2.0, 0, 0]]), np.array([[1.0, 0, 0]])   # collinear
    bary, dist = project_onto_triangles(np.array([[1.5, 1.0, 0]]), a, b, c)
    p = bary @ np.r_[a, b, c]
    np.testing.assert_allclose(p, [[1.5, 0, 0]], atol=1e-12)
    assert dist[0] == pytest.approx(1.0)


@pytest.fixture(scope="module")
def mesh():
    v, f = bumpy_surface(resolution=30, seed=4)
    return decimate(v, f, 1500)


def test_closest_points_on_surface_are_the_exhaustive_projection(mesh):
    v, f = mesh
    rng = np.random.default_rng(0)
    q = v[rng.choice(len(v), 60)] + rng.normal(scale=2.0, size=(60, 3))
    sp = closest_points_on_surface(v, f, q)
    got = sp.positions(v, f)
    n_f = len(f)
    for i in range(len(q)):
        bary, dist = project_onto_triangles(np.repeat(q[i:i + 1], n_f, 0), v[f[:, 0]], v[f[:, 1]], v[f[:, 2]])
        assert np.sum((got[i] - q[i]) ** 2) == pytest.approx(dist.min(), rel=1e-4, abs=1e-6)


def test_vertex_faces_lists_every_incident_face(mesh):
    v, f = mesh
    start, ids = vertex_faces(f, len(v))
    for vert in (0, 17, len(v) - 1):
        assert set(ids[start[vert]:start[vert + 1]]) == set(np.flatnonzero((f == vert).any(axis=1)))


def test_precise_map_is_never_farther_than_the_vertex_map_and_lands_between_vertices(mesh):
    v, f = mesh
    rng = np.random.default_rng(1)
    emb_dst = np.c_[v / 10.0, np.sin(v / 7.0)]                          # a smooth 6-d embedding
    src = v[rng.choice(len(v), 300)] + rng.normal(scale=0.4, size=(300, 3))   # points between vertices
    emb_src = np.c_[src / 10.0, np.sin(src / 7.0)]
    t2s = np.argmin(((emb_src[:, None] - emb_dst[None]) ** 2).sum(-1), axis=1)
    sp = precise_pointmap(emb_src, emb_dst, f, t2s)
    emb_at = np.einsum("nc,ncd->nd", sp.barycentric, emb_dst[f[sp.triangles]])
    d_precise = np.sum((emb_at - emb_src) ** 2, axis=1)
    d_vertex = np.sum((emb_dst[t2s] - emb_src) ** 2, axis=1)
    assert np.all(d_precise <= d_vertex + 1e-12)
    assert np.mean(d_precise < 0.5 * d_vertex) > 0.5                   # usually much nearer
    assert np.all(np.isin(t2s, f[sp.triangles]))                         # around the vertex match


def test_registration_quality_counts_duplicates_and_zero_area_faces():
    pts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [1, 1, 0]])   # point 3 duplicates 1
    faces = np.array([[0, 1, 2], [1, 3, 4], [2, 1, 4]])                          # face 1 has zero area
    q = registration_quality(pts, faces)
    assert q["duplicate_rate"] == pytest.approx(1 / 5)
    assert q["zero_area_face_rate"] == pytest.approx(1 / 3)


def test_surface_points_nearest_corner():
    sp = SurfacePoints(np.array([1, 0]), np.array([[0.1, 0.7, 0.2], [0.5, 0.25, 0.25]]))
    assert sp.nearest_corner(np.array([[0, 1, 2], [3, 4, 5]])).tolist() == [4, 0]


def test_collapsed_faces_are_spread_on_the_surface_and_nothing_else_moves():
    """Three faces' corners folded onto one surface point (a rim fold): after relaxing, no face of
    the registered mesh is collapsed, every point lies on the subject, untouched points stay, and
    the result moves with a rigid motion of the subject."""
    from kneefm.correspondence.surface_points import relax_collapsed_faces
    from kneefm.geometry.build import make_shape
    from kneefm.geometry.mesh_ops import face_normals_and_areas
    from tests.helpers.meshes import icosphere

    tv, tf = icosphere(3, radius=20.0)
    template = make_shape(tv, tf, k=6)
    sv, sf = icosphere(4, radius=21.0)
    surface = closest_points_on_surface(sv, sf, template.verts)
    fold = np.unique(template.faces[[0, 1, 2]])                     # the corners of three adjacent faces
    folded_at = closest_points_on_surface(sv, sf, template.verts[fold[:1]] * 21 / 20)
    surface.triangles[fold] = folded_at.triangles[0]
    surface.barycentric[fold] = folded_at.barycentric[0]
    before = surface.positions(sv, sf)
    _, tmpl_area = face_normals_and_areas(template.verts, template.faces)
    assert (face_normals_and_areas(before, template.faces)[1] < 0.01 * tmpl_area).sum() >= 3

    relaxed = relax_collapsed_faces(surface, template, sv, sf)
    after = relaxed.positions(sv, sf)
    _, area = face_normals_and_areas(after, template.faces)
    assert np.all(area >= 0.01 * tmpl_area)
    far = np.setdiff1d(np.arange(template.n_verts), np.unique(np.r_[fold, template.faces[np.isin(
        template.faces, fold).any(1)].ravel()]))
    np.testing.assert_array_equal(after[far], before[far])          # only the fold and its ring may move
    on_surface = closest_points_on_surface(sv, sf, after).positions(sv, sf)
    np.testing.assert_allclose(after, on_surface, atol=1e-4)

    angle = np.radians(25.0)
    R = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    t = np.array([40.0, -7.0, 3.0])
    moved_sv = sv @ R.T + t
    moved = SurfacePoints(surface.triangles.copy(), surface.barycentric.copy())
    moved_after = relax_collapsed_faces(moved, template, moved_sv, sf).positions(moved_sv, sf)
    np.testing.assert_allclose(moved_after, after @ R.T + t, atol=1e-3)
