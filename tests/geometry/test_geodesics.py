"""Heat-method geodesics against exact distances (sphere, plane), potpourri3d, and their building blocks."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from kneefm.errors import KneeFMError
from kneefm.geometry.geodesics import GeodesicSolver, _BlockCholesky, _gradient_operator, intrinsic_delaunay
from kneefm.geometry.laplacian import cotangent_laplacian, lumped_mass
from kneefm.geometry.mesh_ops import face_normals_and_areas
from tests.helpers.meshes import bumpy_ellipsoid, decimate, icosphere


def jittered_plane(n: int = 41, size: float = 40.0, seed: int = 0):
    """A flat square ``[0, size]^2`` (z = 0), grid with interior vertices jittered, diagonals alternating."""
    g = np.linspace(0.0, size, n)
    x, y = np.meshgrid(g, g, indexing="ij")
    verts = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    interior = (x.ravel() > 0) & (x.ravel() < size) & (y.ravel() > 0) & (y.ravel() < size)
    h = size / (n - 1)
    verts[interior, :2] += np.random.default_rng(seed).uniform(-0.3 * h, 0.3 * h, (interior.sum(), 2))
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    flip = ((np.arange(n - 1)[:, None] + np.arange(n - 1)[None, :]) % 2).ravel().astype(bool)
    f1 = np.where(flip[:, None], np.stack([a, b, d], 1), np.stack([a, b, c], 1))
    f2 = np.where(flip[:, None], np.stack([b, c, d], 1), np.stack([a, c, d], 1))
    return verts, np.concatenate([f1, f2]).astype(np.int64)


def relative_errors(d: np.ndarray, exact: np.ndarray, sources: np.ndarray) -> tuple[float, float]:
    """Mean and max of ``|d - exact| / max(exact)`` over all rows (normalised by the largest distance)."""
    err = np.abs(d - exact) / exact.max()
    return float(err.mean()), float(err.max())


def sphere_reference(sub: int = 4, r: float = 3.0):
    verts, faces = icosphere(sub, radius=r)
    sources = np.array([0, 100, 1234, 2000])
    exact = r * np.arccos(np.clip(verts[sources] @ verts.T / r ** 2, -1, 1))
    return verts, faces, sources, exact


def plane_reference():
    verts, faces = jittered_plane()
    sources = np.array([840, 400, 1300])            # interior vertices
    exact = np.linalg.norm(verts[sources][:, None] - verts[None], axis=2)
    return verts, faces, sources, exact


@pytest.mark.parametrize("reference", [sphere_reference, plane_reference])
def test_exact_distances_at_least_as_accurate_as_potpourri3d(reference):
    pp3d = pytest.importorskip("potpourri3d")
    verts, faces, sources, exact = reference()
    ours = GeodesicSolver(verts, faces).distances(sources)
    solver = pp3d.MeshHeatMethodDistanceSolver(verts, faces)
    theirs = np.stack([solver.compute_distance(int(s)) for s in sources])
    mean_o, max_o = relative_errors(ours, exact, sources)
    mean_t, max_t = relative_errors(theirs, exact, sources)
    assert mean_o < 0.01 and max_o < 0.04
    assert mean_o <= 1.02 * mean_t and max_o <= 1.02 * max_t, (mean_o, max_o, mean_t, max_t)
    np.testing.assert_array_equal(ours[np.arange(len(sources)), sources], 0.0)


def test_heat_geodesics_on_sphere_match_great_circle_distances():
    verts, faces, sources, exact = sphere_reference()
    d = GeodesicSolver(verts, faces).distances(sources)
    assert np.abs(d - exact).max() < 0.03 * np.pi * 3.0
    assert np.mean(np.abs(d - exact)) < 0.01 * np.pi * 3.0


def test_decimated_mesh_needs_the_intrinsic_delaunay_laplacian():
    """On a quadric-decimated mesh with near-degenerate triangles the plain cotangent heat method
    gives distances far below the Euclidean ones (impossible); the intrinsic Delaunay one does not."""
    v, f = decimate(*bumpy_ellipsoid(5), 3000)
    sources = np.arange(0, len(v), 97)
    eu = np.linalg.norm(v[sources][:, None] - v[None], axis=2)
    solver = GeodesicSolver(v, f)
    assert solver.n_flips > 0
    d = solver.distances(sources)
    plain = GeodesicSolver(v, f, delaunay=False).distances(sources)
    too_short, too_short_plain = np.mean(d < 0.95 * eu), np.mean(plain < 0.95 * eu)
    assert too_short < 0.03 and too_short_plain > 5 * too_short, (too_short, too_short_plain)
    pp3d = pytest.importorskip("potpourri3d")
    ref = pp3d.MeshHeatMethodDistanceSolver(v, f)
    theirs = np.stack([ref.compute_distance(int(s)) for s in sources])
    assert np.abs(d - theirs).mean() < 0.01 * theirs.max()


def test_sources_in_chunks_and_one_at_a_time_agree():
    v, f = icosphere(3, radius=2.0)
    solver = GeodesicSolver(v, f)
    many = solver.distances(np.arange(len(v)))        # several blocks of right-hand sides
    for s in (0, 7, len(v) - 1):
        np.testing.assert_allclose(solver.distances([s])[0], many[s], atol=1e-10)
    np.testing.assert_allclose(many, many.T, atol=0.05 * many.max())   # heat distances are nearly symmetric


def test_block_cholesky_solves_spd_systems():
    v, f = bumpy_ellipsoid(3)
    W, m = cotangent_laplacian(v, f), lumped_mass(v, f)
    A = (sp.diags(m) + W).tocsc()
    B = np.random.default_rng(0).normal(size=(len(v), 9))
    for min_rows in (1, 8, 10 ** 9):                   # all sparse levels .. all dense
        X = _BlockCholesky(A, min_rows=min_rows).solve(B)
        np.testing.assert_allclose(A @ X, B, atol=1e-10 * np.abs(B).max())


def test_gradient_operator_reproduces_the_cotangent_laplacian():
    v, f = bumpy_ellipsoid(3)
    lengths = np.linalg.norm(v[f[:, [1, 2, 0]]] - v[f], axis=2)
    G, areas = _gradient_operator(f, lengths, len(v))
    W = G.T @ sp.diags(np.tile(areas, 2)) @ G
    assert abs(W - cotangent_laplacian(v, f)).max() < 1e-10 * abs(W).max()
    mass = np.bincount(f.ravel(), weights=np.repeat(areas / 3, 3), minlength=len(v))
    np.testing.assert_allclose(mass, lumped_mass(v, f), rtol=1e-10)
    # the gradient of a linear function u = v . a is exact: |grad u| = |a projected on the face|
    a = np.array([0.3, -1.2, 0.7])
    g = G @ (v @ a)
    normals, _ = face_normals_and_areas(v, f)
    tangential = a - (normals @ a)[:, None] * normals
    np.testing.assert_allclose(np.hypot(g[:len(f)], g[len(f):]), np.linalg.norm(tangential, axis=1), rtol=1e-9)


def test_intrinsic_delaunay_keeps_the_metric_and_makes_edge_weights_nonnegative():
    v, f = decimate(*bumpy_ellipsoid(5), 3000)
    tri, lengths, _, flips = intrinsic_delaunay(v, f)
    assert flips > 0 and tri.shape == f.shape
    G, areas = _gradient_operator(tri, lengths, len(v))
    W = (G.T @ sp.diags(np.tile(areas, 2)) @ G).tocoo()
    off = W.row != W.col
    assert W.data[off].max() <= 1e-8 * abs(W.data).max()     # cot a + cot b >= 0 on every edge
    _, area0 = _gradient_operator(f, np.linalg.norm(v[f[:, [1, 2, 0]]] - v[f], axis=2), len(v))
    np.testing.assert_allclose(areas.sum(), area0.sum(), rtol=1e-4)   # same surface (mollified lengths)
    np.testing.assert_array_equal(np.sort(np.unique(tri)), np.arange(len(v)))


def test_disconnected_components_are_unreachable():
    v, f = icosphere(2)
    v2 = np.vstack([v, v + [5.0, 0, 0]])
    f2 = np.vstack([f, f + len(v)])
    d = GeodesicSolver(v2, f2).distances([0, len(v) + 3])
    assert np.all(np.isinf(d[0, len(v):])) and np.all(np.isfinite(d[0, :len(v)]))
    assert np.all(np.isinf(d[1, :len(v)])) and d[1, len(v) + 3] == 0
    alone = GeodesicSolver(v, f).distances([0, 3])
    np.testing.assert_allclose(d[0, :len(v)], alone[0], atol=1e-9)
    np.testing.assert_allclose(d[1, len(v):], alone[1], atol=1e-9)


def test_bad_input_raises():
    v, f = icosphere(1)
    solver = GeodesicSolver(v, f)
    with pytest.raises(KneeFMError, match="out of range"):
        solver.distances([len(v)])
    with pytest.raises(KneeFMError, match="vertex indices"):
        solver.distances([0.5])
    with pytest.raises(KneeFMError, match="face indices"):
        GeodesicSolver(v, f + 1000)
    with pytest.raises(KneeFMError, match="finite"):
        GeodesicSolver(np.full_like(v, np.nan), f)
    with pytest.raises(KneeFMError, match="positive area"):
        GeodesicSolver(np.vstack([v, [[9.0, 9.0, 9.0]]]), f)
