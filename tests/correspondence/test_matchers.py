import dataclasses

import numpy as np
import pytest

from kneefm.correspondence.matchers import (MATCHERS, Matcher, MatchResult, get_matcher, register_matcher)
from kneefm.correspondence.orientation import extrinsic_distortion, kabsch
from kneefm.errors import KneeFMError
from tests.helpers.meshes import (decimate, hks, make, mirror_symmetric_surface, rotation, smooth_fields, sphere_parameters,
                       wks)

FM_CASES = [("icp", {}), ("fm_procrustes", {}), ("fm_procrustes", {"refine": "zoomout", "zoomout_k_start": 15}),
            ("fm_optimization", {})]


def descriptors(shape):
    return np.c_[hks(shape), wks(shape)]


def errors(result, S, truth):
    return np.linalg.norm(S.verts[result.t2s] - truth, axis=1)


@pytest.mark.parametrize("name,params", FM_CASES)
def test_matchers_on_non_isometric_pair_with_different_vertex_counts(decimated_pair, name, params):
    T, S, truth, F_T, F_S = decimated_pair
    assert T.n_verts != S.n_verts
    chance = np.mean(np.linalg.norm(S.verts[np.random.default_rng(0).integers(0, S.n_verts, T.n_verts)] - truth,
                                    axis=1))
    res = get_matcher(name, **params).match(T, S, F_T, F_S)
    assert isinstance(res, MatchResult)
    assert res.t2s.shape == (T.n_verts,) and res.t2s.dtype == np.int64
    assert res.t2s.min() >= 0 and res.t2s.max() < S.n_verts
    assert "total" in res.timings and all(v >= 0 for v in res.timings.values())
    if name != "icp":
        assert res.C.shape[0] >= res.C.shape[1] >= 35
    err = errors(res, S, truth)
    # rigid ICP cannot follow the ~8 % non-rigid stretch (~2.7 mm); functional maps can
    assert err.mean() < (0.1 if name == "icp" else 0.05) * chance, (err.mean(), chance)


def test_stiefel_with_rectangular_map(decimated_pair):
    T, S, truth, F_T, F_S = decimated_pair
    res = get_matcher("fm_optimization", k=30, k_extra=5, alpha=1.0, beta=0.0).match(T, S, F_T, F_S)
    assert res.extras["C_initial"].shape == (35, 30)
    assert errors(res, S, truth).mean() < 2.0


@pytest.fixture(scope="module", params=["symmetric", "plate"])
def symmetric_pair(request):
    radii = (30.0, 20.0, 14.0) if request.param == "symmetric" else (30.0, 20.0, 1.2)
    v, f = mirror_symmetric_surface(50, radii)
    vt, ft = decimate(v, f, 3000)
    vs, fs = decimate(v, f, 2600)
    R, t = rotation([1.0, 2.0, 0.5], 20.0), np.array([10.0, -5.0, 3.0])
    T, S = make(vt, ft), make(vs @ R.T + t, fs)
    # descriptors as blind to the symmetry as intrinsic ones: folded in x (and in z for the plate)
    axes = (0,) if request.param == "symmetric" else (0, 2)
    F_T = smooth_fields(sphere_parameters(vt, radii), symmetric_axes=axes)
    F_S = smooth_fields(sphere_parameters(vs, radii), symmetric_axes=axes)
    return T, S, T.verts @ R.T + t, R, F_T, F_S


@pytest.mark.parametrize("name,params", [("fm_procrustes", {}), ("fm_optimization", {})])
def test_orientation_prior_resolves_symmetric_flips_and_plate_sides(symmetric_pair, name, params):
    T, S, truth, R, F_T, F_S = symmetric_pair
    res = get_matcher(name, **params).match(T, S, F_T, F_S)
    err = errors(res, S, truth)
    same_side = np.mean(np.sum(S.normals[res.t2s] * (T.normals @ R.T), axis=1) > 0)
    assert err.mean() < 1.0 and same_side > 0.98, (err.mean(), same_side)


def test_intrinsic_matching_is_blind_to_the_symmetry(symmetric_pair):
    """The failure mode the prior addresses: without it the symmetric descriptors leave the flip
    undecided, and the map of the flip fits them as well as the true map."""
    T, S, truth, R, F_T, F_S = symmetric_pair
    from kneefm.correspondence.fmap_solvers import descriptor_coefficients
    from kneefm.correspondence.pointmap import fmap_from_pointmap
    from scipy.spatial import cKDTree

    tree = cKDTree(S.verts)
    maps = [tree.query(truth)[1], tree.query((T.verts * [-1.0, 1.0, 1.0]) @ R.T + [10.0, -5.0, 3.0])[1]]
    A = descriptor_coefficients(T, F_T, 20, standardise=True)
    B = descriptor_coefficients(S, F_S, 20, standardise=True)
    maps.append(np.random.default_rng(0).integers(0, S.n_verts, T.n_verts))      # a wrong map
    fits = [np.linalg.norm(fmap_from_pointmap(m, T, S, 20) @ A - B) / np.linalg.norm(B) for m in maps]
    assert max(fits[:2]) < 0.1 < 0.5 < fits[2]      # true and mirrored maps both fit the descriptors


def test_extrinsic_distortion_detects_mirror_maps(symmetric_pair):
    T, S, truth, R = symmetric_pair[:4]
    from scipy.spatial import cKDTree

    true_map = cKDTree(S.verts).query(truth)[1]
    mirrored = cKDTree(S.verts).query((T.verts * [-1.0, 1.0, 1.0]) @ R.T + [10.0, -5.0, 3.0])[1]
    d_true, d_mirror = extrinsic_distortion(true_map, T, S), extrinsic_distortion(mirrored, T, S)
    assert d_true < 1.0
    # a mirror is no rigid motion; for a thin plate it is close to a 180° turn (faces swapped), so the
    # residual is only ~2x the thickness there: still clearly above the true map's
    assert d_mirror > 3.0 * d_true


def test_kabsch_recovers_rotation():
    r = np.random.default_rng(0)
    P = r.normal(size=(50, 3))
    Rt, t = rotation([1, 1, 0], 130.0), np.array([1.0, 2.0, 3.0])
    R, tt = kabsch(P, P @ Rt.T + t)
    assert np.allclose(R, Rt) and np.allclose(tt, t)


def test_disconnected_mesh_is_refused(bumpy):
    T, v, f = bumpy
    v2 = np.r_[v, v + [200.0, 0, 0]]
    f2 = np.r_[f, f + len(v)]
    S = make(v2, f2, allow_disconnected=True)
    assert np.sum(S.evals < 1e-8 * S.evals.max()) == 2
    with pytest.raises(KneeFMError, match="connected components"):
        get_matcher("fm_procrustes").match(T, S, descriptors(T), np.ones((S.n_verts, 40)))


def test_bad_descriptors_are_refused(bumpy):
    T = bumpy[0]
    F = descriptors(T)
    m = get_matcher("fm_procrustes", orientation_prior="none")
    with pytest.raises(KneeFMError, match="required"):
        m.match(T, T, None, F)
    with pytest.raises(KneeFMError, match="rows"):
        m.match(T, T, F, F[:-3])
    bad = F.copy()
    bad[5] = np.nan
    with pytest.raises(KneeFMError, match="NaN"):
        m.match(T, T, F, bad)
    with pytest.raises(KneeFMError, match="channels"):
        m.match(T, T, F, F[:, :-1])
    with pytest.raises(KneeFMError, match="underdetermined"):
        m.match(T, T, F[:, :10], F[:, :10])


def test_registry():
    from kneefm.correspondence import matcher_class, registered_methods

    assert registered_methods()[:5] == ("icp", "fm_procrustes", "fm_optimization", "fmnet", "deep_fmap")
    assert matcher_class("fmnet").trainable and matcher_class("fmnet").needs_descriptors
    assert not matcher_class("icp").needs_descriptors and matcher_class("icp").label == "ICP"
    with pytest.raises(KneeFMError, match="trained first"):
        get_matcher("fmnet")
    with pytest.raises(KneeFMError, match="unknown correspondence method"):
        get_matcher("nope")
    with pytest.raises(KneeFMError, match="bad parameters"):
        get_matcher("fm_procrustes", not_a_param=1)
    with pytest.raises(KneeFMError, match="refinement"):
        get_matcher("fm_procrustes", refine="magic")

    @register_matcher("_test_identity")
    class Identity(Matcher):
        def _match(self, template, subject, template_desc, subject_desc):
            return MatchResult(t2s=np.arange(template.n_verts))

    try:
        assert isinstance(get_matcher("_test_identity"), Identity)
        with pytest.raises(KneeFMError, match="already registered"):
            register_matcher("_test_identity")(type("Other", (Matcher,), {}))
    finally:
        MATCHERS.pop("_test_identity")


@pytest.mark.parametrize("name", ["fm_procrustes", "fm_optimization"])
def test_repeated_matches_are_identical(decimated_pair, name):
    """Runs are reproducible from their seed: Open3D's pre-alignment ICP jitters by ~1e-14 between
    calls, which the functional-map pipeline must not amplify into different maps."""
    from kneefm.correspondence import knee_frame
    from kneefm.geometry.knee_anchor import sample_anchor_points

    T, S, _, F_T, F_S = decimated_pair
    T, S = (dataclasses.replace(s, anchor=sample_anchor_points(s.verts, 500)) for s in (T, S))
    matcher = get_matcher(name, k=20)
    first = matcher.match(T, S, F_T, F_S)
    knee_frame._ALIGNMENTS.clear()                 # the knees' alignment recomputed too
    second = matcher.match(T, S, F_T, F_S)
    assert np.array_equal(first.t2s, second.t2s)
    assert np.array_equal(first.extras["transform"], second.extras["transform"])
