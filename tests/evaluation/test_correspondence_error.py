import numpy as np
import pytest

from kneefm.errors import KneeFMError
from kneefm.evaluation.correspondence_error import (correspondence_errors, euclidean_errors, gt_fmap_floor,
                                                    pck_curve, summarise_errors)
from kneefm.geometry.build import make_shape


@pytest.fixture(scope="module")
def sphere():
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(radius=10.0, resolution=30)
    return make_shape(np.asarray(m.vertices), np.asarray(m.triangles), k=20)


def test_hand_computed_euclidean_errors(sphere):
    S = sphere
    true_points = S.verts[:4] + np.array([[0, 0, 0], [3, 4, 0], [0, 0, 1], [1, 2, 2]], float)
    t2s = np.arange(4)
    assert np.allclose(euclidean_errors(t2s, S, true_points), [0, 5, 1, 3])


def test_summary_and_identity(sphere):
    S = sphere
    err = correspondence_errors(np.arange(S.n_verts), S, S, S.verts, geodesic_samples=50)
    s = summarise_errors(err)
    assert s["mean_mm"] == 0 and s["p90_mm"] == 0 and s["geodesic_mean"] == 0
    e = {"euclidean": np.array([1.0, 2.0, 3.0, 10.0]), "geodesic": np.array([0.1, 0.3])}
    s = summarise_errors(e)
    assert s["mean_mm"] == 4.0 and s["median_mm"] == 2.5 and np.isclose(s["p90_mm"], 7.9)
    assert np.isclose(s["geodesic_mean"], 0.2)


def test_pck_monotone_and_complete():
    e = np.random.default_rng(0).exponential(2.0, 500)
    th = np.linspace(0, 20, 50)
    p = pck_curve(e, th)
    assert np.all(np.diff(p) >= 0) and p[0] == 0.0
    assert pck_curve(e, [1e9])[0] == 1.0
    assert np.isclose(pck_curve(np.array([1.0, 2.0, 3.0, 4.0]), [2.0])[0], 0.5)


def test_geodesic_close_to_euclidean_for_nearby_points(sphere):
    S = sphere
    r = np.random.default_rng(1)
    src = r.choice(S.n_verts, 40, replace=False)
    # predicted vertex = a vertex 3-5 mm (several edges) from the true vertex on a 10 mm sphere,
    # where arc / chord < 1.01 and the heat method's one-ring smoothing error has faded
    d = np.linalg.norm(S.verts[:, None, :] - S.verts[None, src, :], axis=2)
    d[(d < 3.0) | (d > 5.0)] = np.inf
    pred = np.argmin(d, axis=0)
    t2s = np.arange(S.n_verts)
    t2s[src] = pred
    err = correspondence_errors(t2s, S, S, S.verts, geodesic_samples=None)
    geo_mm = err["geodesic"][src] * np.sqrt(S.area)
    eu = err["euclidean"][src]
    assert np.all(eu > 0)
    # heat method (t = h^2) errs by up to ~10% a few edges from the source on this coarse UV sphere
    assert np.allclose(geo_mm, eu, rtol=0.12)
    assert abs(np.mean(geo_mm / eu) - 1.0) < 0.06
    assert np.all(err["geodesic"][np.setdiff1d(np.arange(S.n_verts), src)] == 0)


def test_gt_floor_small_and_decreasing_in_k(sphere):
    S = sphere
    f5 = gt_fmap_floor(S, S, S.verts, k=4, geodesic_samples=20)
    f20 = gt_fmap_floor(S, S, S.verts, k=20, geodesic_samples=20)
    assert f20["mean_mm"] <= f5["mean_mm"] and f20["mean_mm"] < 0.5


def test_geodesic_samples_zero_scores_euclidean_only(sphere):
    S = sphere
    t2s = np.roll(np.arange(S.n_verts), 1)
    err = correspondence_errors(t2s, S, S, S.verts, geodesic_samples=0)
    assert err["geodesic"].size == 0 and err["euclidean"].shape == (S.n_verts,)
    summary = summarise_errors(err)
    assert np.isnan(summary["geodesic_mean"]) and summary["mean_mm"] > 0
    with pytest.raises(KneeFMError, match="geodesic_samples"):
        correspondence_errors(t2s, S, S, S.verts, geodesic_samples=-1)


def test_bad_inputs(sphere):
    with pytest.raises(KneeFMError, match="true_points"):
        correspondence_errors(np.arange(sphere.n_verts), sphere, sphere, sphere.verts[:-1])
    with pytest.raises(KneeFMError, match="point map"):
        correspondence_errors(np.arange(5), sphere, sphere, sphere.verts)
