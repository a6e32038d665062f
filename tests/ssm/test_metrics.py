import numpy as np
import pytest

from kneefm.ssm.metrics import compactness, generalisation, nearest_distances, paired_distance, specificity
from kneefm.ssm.model import ShapeModel


def _tiny_model():
    """Two points, mean [[0,0,0],[1,0,0]], one mode moving point 0 along x, lambda = 1 (total 2)."""
    p = np.zeros((6, 1))
    p[0, 0] = 1.0
    return ShapeModel(np.array([0, 0, 0, 1, 0, 0.0]), p, np.array([1.0]), {"A": slice(0, 2)}, total_variance=2.0)


def test_compactness_by_hand():
    m = ShapeModel(np.zeros(6), np.eye(6)[:, :2], np.array([3.0, 1.0]), {"A": slice(0, 2)}, total_variance=5.0)
    np.testing.assert_allclose(compactness(m), [0.6, 0.8])


def test_generalisation_by_hand():
    model = _tiny_model()
    y = np.array([[[2.0, 1, 0], [1, 0, 2]], [[0, 0, 0], [1, 0, 0]], [[-1, 0, 0], [1, 3, 4]]])
    g = generalisation(model, y, n_modes=[0, 1], align=False)
    # m = 0: shape 1: (sqrt5 + 2)/2, shape 2: 0, shape 3: (1 + 5)/2
    # m = 1: x of point 0 fitted: shape 1: (1 + 2)/2, shape 2: 0, shape 3: (0 + 5)/2
    np.testing.assert_allclose(g["per_shape"], [[(5 ** 0.5 + 2) / 2, 0, 3], [1.5, 0, 2.5]])
    np.testing.assert_allclose(g["distance"], [((5 ** 0.5 + 2) / 2 + 3) / 3, 4 / 3])
    seen = []
    generalisation(model, y, n_modes=[1], align=False, hook=lambda m, r, t: seen.append((m, r.shape)))
    assert seen == [(1, (3, 2, 3))]


def test_nearest_distance_by_hand():
    shapes = np.array([[[0.0, 0, 0], [0, 0, 0]], [[3, 4, 0], [0, 0, 0]], [[9, 9, 9], [9, 9, 9]]])
    x = np.array([[[3.0, 4, 0], [1, 0, 0]]])
    # d(x, Y1) = (5 + 1)/2 = 3, d(x, Y2) = (0 + 1)/2 = 0.5
    assert nearest_distances(x, shapes, "mean")[0] == pytest.approx(0.5)
    assert nearest_distances(x, shapes, "rms")[0] == pytest.approx(np.sqrt(0.5))
    np.testing.assert_allclose(paired_distance(np.repeat(x, 3, 0), shapes, "mean")[:2], [3, 0.5])


@pytest.mark.parametrize("candidates", [None, 5, 40])
def test_nearest_equals_brute_force(rng, candidates):
    shapes = rng.normal(size=(40, 50, 3)) + rng.normal(size=(40, 1, 1)) * 3
    samples = rng.normal(size=(25, 50, 3))
    brute = np.array([[np.linalg.norm(s - t, axis=1).mean() for t in shapes] for s in samples]).min(1)
    np.testing.assert_allclose(nearest_distances(samples, shapes, "mean", candidates=candidates), brute, rtol=1e-12)
    brute_rms = np.array([[np.sqrt(np.mean(np.sum((s - t) ** 2, 1))) for t in shapes] for s in samples]).min(1)
    np.testing.assert_allclose(nearest_distances(samples, shapes, "rms"), brute_rms, rtol=1e-9)


def test_specificity_matches_direct_computation(rng):
    model = _tiny_model()
    train = np.array([[[-2.0, 0, 0], [1, 0, 0]], [[2, 0, 0], [1, 0, 0]]])
    res = specificity(model, train, n_modes=[0, 1], n_samples=2000, rng=7)
    b = model.sample_coefficients(2000, 7)[:, 0]         # the same draws, U(-3, 3)
    np.testing.assert_allclose(res["per_sample"][1], np.minimum(np.abs(b + 2), np.abs(b - 2)) / 2)
    assert res["specificity"][0] == pytest.approx(1.0)    # the mean is 2 mm from both, at one of 2 points
    # analytic: |b| ~ U(0, 3), E||b| - 2| = (2 + 1/2) / 3 = 5/6, halved over the two points
    assert res["specificity"][1] == pytest.approx(5 / 12, abs=0.03)
