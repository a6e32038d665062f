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


@pytest.mark.parametrize("distance", ["mean", "rms"])
@pytest.mark.parametrize("structures", [None, ["B"]])
def test_generalisation_blocks_equal_whole_reconstructions(rng, distance, structures):
    # the blocked curves against instance() of every count, mode counts out of order included
    n, c = 300, 6
    q = np.linalg.qr(rng.normal(size=(3 * n, c)))[0]
    model = ShapeModel(rng.normal(size=3 * n), q, np.linspace(6, 1, c), {"A": slice(0, 120), "B": slice(120, n)})
    y = model.instance(rng.normal(size=(9, c)) * 2) + 0.2 * rng.normal(size=(9, n, 3))
    ms = [0, 1, 3, 2, 6, 6]
    rows = model.vertex_rows(structures)
    g = generalisation(model, y, n_modes=ms, align=True, distance=distance, structures=structures)
    from kneefm.ssm.metrics import _generalisation_distances, align_to_model

    aligned = align_to_model(model, y)
    b = model.project(aligned)
    for j, m in enumerate(ms):
        rec = model.instance(b[:, :m]) if m else np.broadcast_to(model.mean.reshape(n, 3), y.shape)
        np.testing.assert_allclose(g["per_shape"][j], paired_distance(rec[:, rows], aligned[:, rows], distance),
                                   rtol=1e-12)
    small = _generalisation_distances(model, y, np.array(ms), True, distance, rows, block=7)   # many blocks
    np.testing.assert_allclose(small, g["per_shape"], rtol=1e-12)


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


def _brute_specificity(model, train, ms, n_samples, rng, structures=None, candidates=10):
    """The definition, sample by sample: form X_s(m) = mean + P_m b_s, RMS-nearest candidates,
    exact mean distance to each, minimum. Shapes: -> (M, S)."""
    rows = model.vertex_rows(structures)
    b = model.sample_coefficients(n_samples, rng)
    out = np.empty((len(ms), n_samples))
    for a, m in enumerate(ms):
        x = model.instance(b[:, :m])[:, rows] if m else np.broadcast_to(model.mean.reshape(-1, 3)[rows],
                                                                       (n_samples, len(rows), 3))
        y = train[:, rows]
        for s in range(n_samples):
            sq = ((x[s] - y) ** 2).sum((1, 2))
            cand = np.argsort(sq)[:candidates] if candidates else np.arange(len(y))
            out[a, s] = min(np.linalg.norm(x[s] - y[j], axis=1).mean() for j in cand)
    return out


@pytest.mark.parametrize("candidates", [3, None])
def test_specificity_equals_the_definition_sample_by_sample(rng, candidates):
    """Coefficient-space pre-selection, bound-pruned exact distances, per-structure rows: the
    same numbers as forming every sample (SOMOS-like weights: modes not orthonormal on a part)."""
    from kneefm.ssm.multi_structure import weighted_model

    n, ms = 120, [0, 1, 3, 6]
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    base = np.stack([np.cos(t) * 20, np.sin(t) * 12, np.sin(2 * t) * 3], 1)            # smooth ring
    fields = rng.normal(size=(6, 1, 3)) * np.stack([np.cos(k * t) for k in range(1, 7)])[:, :, None]
    shapes = base + np.einsum("sk,knc->snc", rng.normal(size=(30, 6)) * [4, 3, 2, 1.5, 1, .5], fields)
    shapes[15:] = shapes[:15] + rng.normal(scale=0.02, size=(15, 1, 3))  # near twins: close candidates
    shapes += rng.normal(scale=0.05, size=shapes.shape)
    slices = {"FB": slice(0, 70), "FC": slice(70, n)}
    model = weighted_model(shapes, slices, {"FB": 1.0, "FC": 0.3}, variance=0.999)
    assert model.n_modes >= 6
    for structures in (None, ["FC"]):
        res = specificity(model, shapes, n_modes=ms, n_samples=60, rng=3, structures=structures,
                          candidates=candidates)
        ref = _brute_specificity(model, shapes, ms, 60, 3, structures, candidates)
        np.testing.assert_allclose(res["per_sample"], ref, rtol=1e-12)
        np.testing.assert_allclose(res["specificity"], ref.mean(1), rtol=1e-12)


def test_spatial_groups_partition_and_the_group_bound_holds(rng):
    from kneefm.ssm.metrics import _group_sums, _norm_sums, _planar, spatial_groups

    pts = rng.normal(size=(1000, 3)) * [30, 10, 5]
    order, starts = spatial_groups(pts, size=16)
    assert np.array_equal(np.sort(order), np.arange(1000))                  # a partition
    sizes = np.diff(np.r_[starts, 1000])
    assert sizes.max() <= 16 and sizes.min() >= 1
    # groups are compact: their spread is far below the cloud's
    spread = max(np.ptp(pts[order[s:s + k]], 0).max() for s, k in zip(starts, sizes))
    assert spread < 0.5 * np.ptp(pts, 0).max()
    # the bound sum_g ||sum_{i in g} e_i|| <= sum_i ||e_i||, tight for a smooth field
    a, b = _planar(pts[None] + rng.normal(size=(5, 1000, 3))), _planar(pts[None])
    exact = _norm_sums(a, b)
    lower = _norm_sums(_group_sums(a, (order, starts)), _group_sums(b, (order, starts)))
    assert np.all(lower <= exact * (1 + 1e-12))
    smooth = _planar(pts[None] * 1.01 + 0.3)
    assert _norm_sums(_group_sums(smooth, (order, starts)), _group_sums(b, (order, starts)))[0] == pytest.approx(
        _norm_sums(smooth, b)[0], rel=0.05)


def test_incremental_reconstructions_equal_one_instance_per_mode_count(rng):
    """reconstructions() adds modes along the counts; each equals mean + P[:, :m] b[:, :m] (ShapeModel.instance),
    for ascending counts, counts out of order and repeated, and m = 0 (the mean)."""
    from kneefm.ssm.metrics import reconstructions

    n_points, c = 30, 12
    modes, _ = np.linalg.qr(rng.normal(size=(3 * n_points, c)))
    model = ShapeModel(rng.normal(size=3 * n_points), modes, np.linspace(5, 1, c), {"A": slice(0, n_points)},
                       total_variance=40.0)
    shapes = rng.normal(size=(7, n_points, 3))
    b = model.project(shapes)
    for counts in ([0, 1, 2, 3, 7, 12], [5, 2, 2, 9, 0, 12]):
        for m, rec, tgt in reconstructions(model, shapes, counts, align=False):
            expected = model.instance(b[:, :m]) if m else np.broadcast_to(model.mean.reshape(-1, 3), shapes.shape)
            np.testing.assert_allclose(rec, expected, atol=1e-12)
            np.testing.assert_array_equal(tgt, shapes)
