"""The smooth-deformation fit of a registration: exact on a deformation in its own basis (both
data terms), the point-to-plane normal equations against the closed-form optimum on a plane, it
repairs a map that slid along the surface, its point-to-point position-only energy never
increases, and bad parameters get clear errors."""

import numpy as np
import pytest

from kneefm.correspondence.deformation_fit import _row_normals, fit_smooth_deformation
from kneefm.correspondence.matchers import get_matcher
from kneefm.correspondence.refine import sample_cell_areas, sample_vertices
from kneefm.errors import KneeFMError
from kneefm.geometry.mesh_ops import vertex_normals
from tests.helpers.meshes import make, rotation


def _rigid(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _band_limited_copy(shape, m, scale_mm, seed):
    """The template deformed by ``x + Phi_m D`` with random ``D`` (RMS displacement ~scale_mm)."""
    D = np.random.default_rng(seed).normal(size=(m, 3))
    U = shape.evecs[:, :m] @ D
    U *= scale_mm / np.sqrt(np.mean(np.sum(U ** 2, axis=1)))
    return make(shape.verts + U, shape.faces)


@pytest.mark.parametrize("data_term", ["plane", "point"])
@pytest.mark.parametrize("normal_weight", [0.0, 3.0])
def test_a_deformation_in_the_basis_started_from_the_truth_is_a_fixed_point(bumpy, normal_weight, data_term):
    shape, _, _ = bumpy
    subject = _band_limited_copy(shape, 10, 2.0, seed=0)
    R, t = rotation([0.3, 1.0, 0.2], 20.0), np.array([4.0, -2.0, 7.0])
    moved = make(subject.verts @ R.T + t, subject.faces)
    fit = fit_smooth_deformation(shape, moved, moved.verts, _rigid(R, t), n_basis=10,
                                 normal_weight_mm=normal_weight, max_iter=20, data_term=data_term)
    np.testing.assert_allclose(fit.surface.positions(moved.verts, moved.faces), moved.verts, atol=1e-6)
    assert fit.iterations == 1 and fit.rms_moves[0] < 1e-9


def test_row_normals_are_the_meshs_vertex_normals_at_those_rows(bumpy):
    shape, _, _ = bumpy
    rng = np.random.default_rng(4)
    rows = rng.choice(shape.n_verts, 300, replace=False)
    rows = np.r_[rows, rows[:5]]                                  # repeated rows too
    y = shape.verts + rng.normal(scale=0.5, size=shape.verts.shape)
    np.testing.assert_allclose(_row_normals(shape.faces, rows, shape.n_verts)(y), vertex_normals(y, shape.faces)[rows],
                               atol=1e-12)


def _flat_grid(n: int = 21, half_mm: float = 20.0):
    """A flat square grid in the plane z = 0 as a Shape (open surface, (n², 3) vertices)."""
    u = np.linspace(-half_mm, half_mm, n)
    X, Y = np.meshgrid(u, u, indexing="ij")
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return make(np.c_[X.ravel(), Y.ravel(), np.zeros(n * n)], np.r_[np.c_[a, b, c], np.c_[a, c, d]], k=12)


@pytest.mark.parametrize("map_weight", [0.03, 0.3, 3.0])
def test_point_to_plane_on_a_plane_has_the_closed_form_optimum(map_weight):
    # Subject = template = the plane z = 0; the map's points lie 1.5 mm above it and slid along it
    # by a field in the basis. Point-to-plane pulls only along the normal z, so the optimum is the
    # map's tangential displacement with height 1.5 mu / (1 + mu) (minimiser of z² + mu (z − 1.5)²).
    plane = _flat_grid()
    tangential = plane.evecs[:, 1:4] @ np.array([[3.0, -1.0, 0.0], [1.0, 2.0, 0.0], [-2.0, 1.0, 0.0]])
    start = plane.verts + tangential + [0.0, 0.0, 1.5]
    fit = fit_smooth_deformation(plane, plane, start, np.eye(4), n_basis=6, normal_weight_mm=0.0, max_iter=5,
                                 map_weight=map_weight, data_term="plane")
    displacement = plane.evecs[:, :6] @ fit.coefficients
    np.testing.assert_allclose(displacement[:, :2], tangential[:, :2], atol=1e-8)
    np.testing.assert_allclose(displacement[:, 2], 1.5 * map_weight / (1 + map_weight), atol=1e-8)


def test_the_fit_repairs_a_map_that_slid_along_the_surface(decimated_pair):
    template, subject, true_points, _, _ = decimated_pair
    # a map sliding by up to 6 mm over one side of the shape: true points pushed along the surface
    # by a smooth bump of tangential displacement, then put back on the subject's nearest vertex
    from scipy.spatial import cKDTree

    centre = true_points[np.argmax(true_points[:, 0])]
    bump = np.exp(-np.sum((true_points - centre) ** 2, axis=1) / (2 * 15.0 ** 2))
    direction = np.cross(subject.normals[cKDTree(subject.verts).query(true_points)[1]], [0.0, 0.0, 1.0])
    slid = true_points + 6.0 * bump[:, None] * direction
    start = subject.verts[cKDTree(subject.verts).query(slid)[1]]
    before = np.linalg.norm(start - true_points, axis=1)
    R = np.asarray(rotation([1.0, 2.0, 0.5], 25.0))
    transform = _rigid(R, np.array([10.0, -5.0, 3.0]))
    def error(**params):
        fit = fit_smooth_deformation(template, subject, start, transform, n_basis=20, max_iter=50, **params)
        return np.linalg.norm(fit.surface.positions(subject.verts, subject.faces) - true_points, axis=1)

    free = error(normal_weight_mm=3.0, map_weight=0.0, data_term="point")    # the geometry alone decides
    assert free.mean() < 0.6 * before.mean()
    assert np.percentile(free, 95) < 0.6 * np.percentile(before, 95)
    for held in (error(), error(data_term="point", map_weight=0.3)):        # the map stays a prior
        assert free.mean() < held.mean() < 0.8 * before.mean()


@pytest.mark.parametrize("map_weight", [0.0, 0.5])
def test_position_only_energy_never_increases(decimated_pair, map_weight):
    template, subject, true_points, _, _ = decimated_pair
    rng = np.random.default_rng(2)
    start = subject.verts[rng.integers(0, subject.n_verts, template.n_verts)] * 0.02 + 0.98 * true_points
    samples = sample_vertices(template, 800)
    fit = fit_smooth_deformation(template, subject, start, _rigid(rotation([1.0, 2.0, 0.5], 25.0), [10, -5, 3]),
                                 n_basis=15, normal_weight_mm=0.0, max_iter=25, tol_mm=0.0, map_weight=map_weight,
                                 samples=samples, sample_weights=sample_cell_areas(template, samples),
                                 data_term="point")
    assert fit.iterations >= 3
    assert np.all(np.diff(fit.energies) <= 1e-9 * (1 + fit.energies[:-1]))


@pytest.mark.parametrize("data_term", ["plane", "point"])
def test_the_map_weight_keeps_the_fit_near_the_start(decimated_pair, data_term):
    template, subject, true_points, _, _ = decimated_pair
    T = _rigid(rotation([1.0, 2.0, 0.5], 25.0), [10, -5, 3])
    start = true_points + np.array([0.0, 0.0, 1.5])        # 1.5 mm off the surface along z
    loose = fit_smooth_deformation(template, subject, start, T, n_basis=10, normal_weight_mm=0.0, max_iter=0,
                                   data_term=data_term)
    held = fit_smooth_deformation(template, subject, start, T, n_basis=10, normal_weight_mm=0.0, max_iter=10,
                                  map_weight=1e6, data_term=data_term)
    for fit in (loose, held):   # no iterations, or an overwhelming map weight: the start's own fit
        assert np.linalg.norm(fit.coefficients[0] / np.sqrt(template.area) - (loose.coefficients[0] / np.sqrt(
            template.area))) < 1e-3


@pytest.mark.parametrize("bad", [{"n_basis": 0}, {"normal_weight_mm": -1.0}, {"max_iter": -1},
                                 {"tol_mm": float("nan")}, {"map_weight": -0.5}, {"n_basis": 10 ** 4},
                                 {"data_term": "edge"}, {"data_term": "plane", "map_weight": 0.0}])
def test_bad_parameters_get_clear_errors(bumpy, bad):
    shape, _, _ = bumpy
    with pytest.raises(KneeFMError):
        fit_smooth_deformation(shape, shape, shape.verts, np.eye(4), **bad)


def test_start_points_at_the_samples_only_give_the_same_fit(decimated_pair):
    template, subject, true_points, _, _ = decimated_pair
    start = true_points + np.random.default_rng(3).normal(scale=1.0, size=true_points.shape)
    samples = sample_vertices(template, 500)
    kw = dict(n_basis=15, samples=samples, sample_weights=sample_cell_areas(template, samples))
    T = _rigid(rotation([1.0, 2.0, 0.5], 25.0), [10, -5, 3])
    full, rows = (fit_smooth_deformation(template, subject, p, T, **kw) for p in (start, start[samples]))
    np.testing.assert_array_equal(rows.coefficients, full.coefficients)
    with pytest.raises(KneeFMError, match=r"\(500, 3\)"):
        fit_smooth_deformation(template, subject, start[:400], T, **kw)


def test_start_points_of_the_wrong_shape_are_refused(bumpy):
    shape, _, _ = bumpy
    with pytest.raises(KneeFMError, match="start points"):
        fit_smooth_deformation(shape, shape, shape.verts[:10], np.eye(4))


def test_matchers_apply_the_fit_and_say_so(decimated_pair):
    template, subject, true_points, F_T, F_S = decimated_pair
    plain = get_matcher("fm_procrustes", k=20, refine="zoomout", zoomout_k_max=30, zoomout_step=5)
    fitted = get_matcher("fm_procrustes", k=20, refine="zoomout", zoomout_k_max=30, zoomout_step=5,
                         deform_basis=20)
    r0, r1 = plain.match(template, subject, F_T, F_S), fitted.match(template, subject, F_T, F_S)
    assert r0.extras["deform_iterations"] is None and "deform" not in r0.timings
    assert r1.extras["deform_iterations"] >= 1 and r1.timings["deform"] > 0
    e0 = np.linalg.norm(r0.registered_points(subject) - true_points, axis=1).mean()
    e1 = np.linalg.norm(r1.registered_points(subject) - true_points, axis=1).mean()
    assert e1 < e0
    corner = subject.faces[r1.surface.triangles, np.argmax(r1.surface.barycentric, axis=1)]
    np.testing.assert_array_equal(r1.t2s, corner)
    with pytest.raises(KneeFMError, match="deformation"):
        get_matcher("fm_procrustes", deform_basis=0)


def test_icp_with_the_fit_is_non_rigid_icp(decimated_pair):
    template, subject, true_points, _, _ = decimated_pair      # the subject is deformed non-rigidly
    rigid, non_rigid = get_matcher("icp"), get_matcher("icp", deform_basis=20)
    r0, r1 = rigid.match(template, subject), non_rigid.match(template, subject)
    assert r0.extras["deform_iterations"] is None and r1.extras["deform_iterations"] >= 1
    np.testing.assert_array_equal(r1.extras["transform"], r0.extras["transform"])   # from the same rigid ICP
    e0 = np.linalg.norm(r0.registered_points(subject) - true_points, axis=1).mean()
    e1 = np.linalg.norm(r1.registered_points(subject) - true_points, axis=1).mean()
    assert e1 < 0.7 * e0
    corner = subject.faces[r1.surface.triangles, np.argmax(r1.surface.barycentric, axis=1)]
    np.testing.assert_array_equal(r1.t2s, corner)
    with pytest.raises(KneeFMError, match="data term"):
        get_matcher("icp", deform_basis=20, deform_data_term="edge")
