import numpy as np
import pytest
from scipy.optimize import minimize

from kneefm.errors import KneeFMError
from kneefm.ssm.fitting import fit_pose_and_shape, fit_shape, fit_shapes, map_coefficients, paper_log_penalty
from kneefm.ssm.model import ShapeModel
from kneefm.ssm.multi_structure import weighted_model
from tests.helpers.ssm_sets import generative_set, random_rotation

SL = {"FB": slice(0, 10), "FC": slice(10, 16), "TB": slice(16, 30)}


@pytest.fixture
def model_and_data(rng):
    _, _, b, shapes = generative_set(rng, n_subjects=40, n_points=30, sds=(5.0, 3.0, 1.5))
    model = weighted_model(shapes, SL, {s: 1.0 for s in SL}, n_modes=3)
    return model, shapes


def test_exact_fit_recovers_coefficients(model_and_data, rng):
    model, _ = model_and_data
    b0 = rng.normal(size=3) * np.sqrt(model.eigenvalues)
    y = model.instance(b0)
    res = fit_shape(model, y)
    np.testing.assert_allclose(res.b, b0, atol=1e-9)
    np.testing.assert_allclose(res.b, model.project(y), atol=1e-9)  # Eq. 11
    assert res.rms < 1e-9


def test_missing_structure_predicted_exactly(model_and_data, rng):
    model, _ = model_and_data
    b0 = rng.normal(size=3) * np.sqrt(model.eigenvalues)
    full = model.instance(b0)
    observed = ["FB", "TB"]
    obs_pts = full[model.vertex_rows(observed)]
    for w in (0.0,):
        res = fit_shape(model, obs_pts, observed=observed, reg_weight=w)
        np.testing.assert_allclose(res.points[SL["FC"]], full[SL["FC"]], atol=1e-8)
    # projection on the observed rows alone (the naive use of Eq. 11) is wrong
    naive = model.modes[model.coordinate_index(observed)].T @ (obs_pts.reshape(-1) - model.mean[
        model.coordinate_index(observed)])
    assert np.linalg.norm(naive - b0) > 1e-3
    # a full-size target with observed rows selected gives the same answer
    garbage = full.copy()
    garbage[SL["FC"]] = 1e6
    np.testing.assert_allclose(fit_shape(model, garbage, observed=observed).b, b0, atol=1e-8)


def test_regularised_map_is_posterior_mean_and_shrinks(model_and_data, rng):
    model, shapes = model_and_data
    observed = ["FC"]
    y = shapes[3, SL["FC"]] + rng.normal(size=(6, 3))
    idx = model.coordinate_index(observed)
    a, z = model.modes[idx], y.reshape(-1) - model.mean[idx]
    lam = np.diag(model.eigenvalues)
    norms = []
    for w in (1e-3, 1.0, 10.0, 1e3, 1e6):
        res = fit_shape(model, y, observed=observed, reg_weight=w)
        assert res.converged
        # Gaussian posterior mean, b ~ N(0, Lambda), y = A b + N(0, w I), written in the "Woodbury" form
        post = lam @ a.T @ np.linalg.solve(a @ lam @ a.T + w * np.eye(len(z)), z)
        np.testing.assert_allclose(res.b, post, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(res.b, map_coefficients(model, y, observed, w), rtol=1e-7, atol=1e-9)
        norms.append(np.linalg.norm(res.b))
    assert all(n1 > n2 for n1, n2 in zip(norms, norms[1:]))
    assert norms[-1] < 1e-3 * norms[0]


def test_paper_form_matches_direct_minimisation(rng):
    # small well-scaled model so the printed energy is finite and a generic optimiser can check LM
    _, _, _, shapes = generative_set(rng, n_subjects=20, n_points=4, sds=(2.0, 1.0))
    model = weighted_model(shapes, {"A": slice(0, 4)}, {"A": 1.0}, n_modes=2)
    y = model.instance(np.array([3.0, -2.0])) + 0.1 * rng.normal(size=(4, 3))
    w = 0.05
    res = fit_shape(model, y, reg_weight=w, form="paper")
    z = y.reshape(-1) - model.mean

    def energy(b):
        return np.sum((model.modes @ b - z) ** 2) + np.exp(paper_log_penalty(b, model.eigenvalues, w))

    ref = minimize(energy, np.zeros(2), method="Nelder-Mead", options=dict(xatol=1e-10, fatol=1e-14, maxiter=5000))
    np.testing.assert_allclose(res.b, ref.x, atol=1e-5)
    # explicit density: w / g(b) with g of Eq. 12
    b = np.array([0.3, -0.2])
    lam = model.eigenvalues
    g = np.exp(-0.5 * np.sum(b ** 2 / lam)) / np.sqrt((2 * np.pi) ** 2 * np.prod(lam))
    assert np.exp(paper_log_penalty(b, lam, w)) == pytest.approx(w / g)


def test_paper_form_overflow_is_reported():
    n = 200
    q, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(3 * n, 150)))
    model = ShapeModel(np.zeros(3 * n), q, np.full(150, 1e4), {"A": slice(0, n)})
    with pytest.raises(KneeFMError, match="overflow"):
        fit_shape(model, np.zeros((n, 3)), reg_weight=1e-10, form="paper")
    assert np.allclose(fit_shape(model, np.zeros((n, 3)), reg_weight=1e-10).b, 0)


def test_bad_targets(model_and_data):
    model, _ = model_and_data
    with pytest.raises(KneeFMError, match="points"):
        fit_shape(model, np.zeros((7, 3)), observed=["FC"])
    with pytest.raises(KneeFMError, match="NaN"):
        fit_shape(model, np.full((30, 3), np.nan))
    with pytest.raises(KneeFMError, match="not in this model"):
        fit_shape(model, np.zeros((6, 3)), observed=["TCM"])


@pytest.mark.parametrize("observed, reg_weight, form", [(None, 0.0, "map"), (["FB", "TB"], 0.0, "map"),
                                                       (["FC"], 1.0, "map"), (None, 0.05, "paper")])
def test_fit_shapes_equals_each_fit_alone(model_and_data, rng, observed, reg_weight, form):
    # one shared factorisation for N targets: each result is the brute-force fit of that target alone
    model, shapes = model_and_data
    rows = model.vertex_rows(observed if observed else model.structures)
    targets = shapes[:7, rows] + 0.3 * rng.normal(size=(7, len(rows), 3))
    idx = model.coordinate_index(observed if observed else model.structures)
    a = model.modes[idx] * np.sqrt(model.omega[idx])[:, None]
    many = fit_shapes(model, targets, observed, reg_weight, form)
    assert len(many) == 7
    for y, res in zip(targets, many):
        z = (y.reshape(-1) - model.mean[idx]) * np.sqrt(model.omega[idx])
        if reg_weight == 0:
            ref = np.linalg.lstsq(a, z, rcond=None)[0]                    # brute-force least squares
        elif form == "map":
            ref = np.linalg.solve(a.T @ a + reg_weight * np.diag(1 / model.eigenvalues), a.T @ z)
        else:
            ref = fit_shape(model, y, observed, reg_weight, form).b        # LM on this target alone
        tol = 1e-6 if form == "paper" else 1e-8   # LM stops at a relative gradient of 1e-10
        np.testing.assert_allclose(res.b, ref, rtol=tol, atol=tol)
        np.testing.assert_allclose(res.points, model.instance(ref), atol=1e-7)
        assert res.rms == pytest.approx(np.sqrt(np.mean(np.sum((model.instance(ref)[rows] - y) ** 2, 1))), rel=1e-6)
    assert fit_shapes(model, np.zeros((0, len(rows), 3)), observed) == []
    with pytest.raises(KneeFMError, match=r"\(N, n, 3\)"):
        fit_shapes(model, targets[0], observed)


def _surface_model(rng, n=600):
    """Ellipsoid with an off-centre bump; modes: axis stretch and a bend (smooth, orthonormalised)."""
    k = np.arange(n) + 0.5
    phi, theta = np.arccos(1 - 2 * k / n), np.pi * (1 + 5 ** 0.5) * k
    u = np.c_[np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)]
    bump = 1 + 0.4 * np.exp(-np.sum((u - np.array([0.6, 0.6, 0.5])) ** 2, 1) / 0.1)
    mean = u * np.array([40.0, 25.0, 15.0]) * bump[:, None]
    f1 = np.c_[mean[:, 0], np.zeros(n), np.zeros(n)]
    f2 = np.c_[np.zeros(n), np.zeros(n), (mean[:, 0] / 40.0) ** 2 * 10]
    q, _ = np.linalg.qr(np.c_[f1.reshape(-1), f2.reshape(-1)])
    return ShapeModel(mean.reshape(-1), q, np.array([100.0, 25.0]), {"FB": slice(0, n)})


def test_pose_and_shape_recovers_rigid_motion_and_shape(rng):
    model = _surface_model(rng)
    b0 = np.array([8.0, -4.0])
    r0 = random_rotation(rng, max_angle=np.deg2rad(20))
    t0 = np.array([5.0, -3.0, 12.0])
    target = model.instance(b0) @ r0.T + t0
    target = target[rng.permutation(len(target))]
    fit = fit_pose_and_shape(model, target, max_iter=200, tol=1e-10)
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(fit.rotation, r0, atol=1e-5)
    np.testing.assert_allclose(fit.translation, t0, atol=1e-3)
    np.testing.assert_allclose(fit.b, b0, atol=1e-3)
    assert fit.history[-1] < 1e-3 and fit.history[-1] < fit.history[0]
    # regularised variant still aligns, and shrinks b
    reg = fit_pose_and_shape(model, target, reg_weight=1e3, max_iter=100)
    assert np.linalg.norm(reg.b) < np.linalg.norm(fit.b)


def test_a_model_cut_open_fits_a_longer_target_without_being_pulled_along_it():
    """A bone model cut where the images end (an open surface) fitted to a target that goes on past
    the cut (a segmentation's whole shaft): with its rim the true pose and shape are a fixed point
    of the fit; without it the target points past the cut, all nearest the rim, pull the model
    along the shaft and deform it."""
    from kneefm.applications.seg_regularisation import model_rim
    from kneefm.geometry.field_of_view import Halfspaces, cut_surface
    from tests.helpers.meshes import icosphere

    unit, faces = icosphere(4, 1.0)
    bone = unit * np.array([12.0, 9.0, 40.0])
    bone[:, 0] *= 1 + 0.3 * np.exp(-((unit[:, 2] + 0.6) ** 2) / 0.05)    # a condyle-like bulge, no symmetry
    verts, cut_faces, kept = cut_surface(bone, faces, Halfspaces([[0.0, 0.0, 1.0]], [10.0]))
    n = len(verts)
    mode = np.c_[verts[:, 0], np.zeros(n), np.zeros(n)].reshape(-1)
    model = ShapeModel(verts.reshape(-1), (mode / np.linalg.norm(mode))[:, None], np.array([50.0]),
                       {"FB": slice(0, n)}, faces={"FB": cut_faces})
    rim = model_rim(model)
    assert 0 < rim.sum() < 0.1 * n
    t0 = np.array([3.0, -2.0, 4.0])
    target = {"FB": bone + t0}                                    # the whole bone, 30 mm more shaft
    with_rim = fit_pose_and_shape(model, target, max_iter=200, tol=1e-12, rim=rim, init_translation=t0)
    np.testing.assert_allclose(with_rim.translation, t0, atol=1e-6)
    np.testing.assert_allclose(with_rim.b, 0.0, atol=1e-6)
    pulled = fit_pose_and_shape(model, target, max_iter=200, tol=1e-12, init_translation=t0)
    assert pulled.translation[2] - t0[2] > 0.1 and abs(pulled.b[0]) > 0.3     # up the shaft, and deformed
