"""The deep functional map (method=deep_fmap): inputs, unit-area spectra, the map layer, the matcher."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from kneefm.errors import KneeFMError
from kneefm.models.deep_fmap import (DeepFMapMatcher, DeepFMapNet, DeepShape, TemplateFrame, input_width,
                                     invert_rigid, shape_inputs, adapt_to_pair, unit_area_spectrum,
                                     unsupervised_pair_loss)
from kneefm.models.unsupervised_losses import UnsupervisedFMapLoss
from tests.helpers.meshes import bumpy_surface, make, permuted_copy, rotation

INPUTS = ("xyz", "normals", "wks")


@pytest.fixture(scope="module")
def surface():
    v, f = bumpy_surface(resolution=20, seed=3)
    return make(v, f, k=20), v, f


def _deep_pair(template, other):
    """Both shapes prepared in the template's frame (no pre-alignment), and a small seeded network."""
    frame = TemplateFrame.of(template)
    pair = [DeepShape.build(x, shape_inputs(x, np.eye(4), frame, INPUTS), 12, 20) for x in (template, other)]
    torch.manual_seed(0)
    return pair[0], pair[1], DeepFMapNet(input_width(INPUTS), width=16, out_dim=16, n_blocks=2).eval()


def _rigid(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def test_inputs_of_a_moved_shape_brought_back_are_the_templates(surface):
    T, v, f = surface
    M = _rigid(rotation([0.3, 1.0, -0.2], 25.0), np.array([10.0, -5.0, 3.0]))
    S = make(v @ M[:3, :3].T + M[:3, 3], f, k=20)
    frame = TemplateFrame.of(T)
    x_t = shape_inputs(T, np.eye(4), frame, INPUTS)
    x_s = shape_inputs(S, invert_rigid(M), frame, INPUTS)
    assert x_t.shape == (T.n_verts, input_width(INPUTS)) and x_t.dtype == np.float32
    np.testing.assert_allclose(x_s, x_t, atol=1e-4)
    # xyz are centred on the template centroid and divided by its RMS radius
    w = T.vertex_areas / T.area
    assert np.allclose(w @ x_t[:, :3], 0.0, atol=1e-6)
    assert np.sqrt(w @ np.sum(x_t[:, :3].astype(float) ** 2, 1)) == pytest.approx(1.0, rel=1e-5)
    with pytest.raises(KneeFMError, match="shot"):
        shape_inputs(T, np.eye(4), frame, ("xyz", "shot"))
    with pytest.raises(KneeFMError, match="model.inputs"):
        shape_inputs(T, np.eye(4), frame, ("xyz", "colour"))


def test_unit_area_spectrum_is_orthonormal_and_scale_free(surface):
    T, v, f = surface
    big = make(2.0 * v, f, k=20)
    a, b = unit_area_spectrum(T, 12), unit_area_spectrum(big, 12)
    gram = a["evecs"].T @ (a["mass"][:, None] * a["evecs"])
    assert torch.allclose(gram, torch.eye(12), atol=1e-4)
    assert float(a["mass"].sum()) == pytest.approx(1.0, rel=1e-5)
    torch.testing.assert_close(a["evals"], b["evals"], rtol=1e-4, atol=1e-4)   # unchanged by scaling


def test_identical_shapes_and_features_give_the_identity_map(surface):
    T = surface[0]
    torch.manual_seed(0)
    net = DeepFMapNet(input_width(INPUTS), width=16, out_dim=16, n_blocks=2).eval()
    d = DeepShape.build(T, shape_inputs(T, np.eye(4), TemplateFrame.of(T), INPUTS), 12, 20)
    with torch.no_grad():
        F = net.features(d)
        C_xy, C_yx = net.fmaps(F, F, d, d)
    torch.testing.assert_close(C_xy[0], torch.eye(12), atol=1e-4, rtol=0)
    torch.testing.assert_close(C_yx[0], torch.eye(12), atol=1e-4, rtol=0)


def test_matcher_recovers_a_relabelled_rigidly_moved_copy_exactly(surface):
    """Features are per-vertex functions of inputs that the pre-alignment makes identical: the
    nearest feature of every template vertex is its own copy, whatever the labels or the pose."""
    T, v, f = surface
    R, t = rotation([0.2, -1.0, 0.5], 15.0), np.array([4.0, 2.0, -6.0])
    v2, f2, perm = permuted_copy(v @ R.T + t, f, seed=5)
    S = make(v2, f2, k=20)
    torch.manual_seed(0)
    net = DeepFMapNet(input_width(INPUTS), width=16, out_dim=16, n_blocks=2)
    matcher = DeepFMapMatcher(net, INPUTS, TemplateFrame.of(T), k_eig=20, k=12, refine="none")
    res = matcher.match(T, S)
    assert np.mean(res.t2s == perm) > 0.99
    np.testing.assert_allclose(res.extras["transform"][:3, :3], R, atol=1e-3)


def test_zoomout_grows_the_map_to_a_larger_basis_than_the_networks(surface):
    """``refine="zoomout"`` with ``zoomout_k_max`` above ``k``: the final map is in the larger basis
    (the shapes' 20 eigenpairs, the network's 12), and a moved copy is still matched exactly."""
    T, v, f = surface
    v2, f2, perm = permuted_copy(v + np.array([3.0, -1.0, 2.0]), f, seed=6)
    S = make(v2, f2, k=20)
    torch.manual_seed(0)
    net = DeepFMapNet(input_width(INPUTS), width=16, out_dim=16, n_blocks=2)
    matcher = DeepFMapMatcher(net, INPUTS, TemplateFrame.of(T), k_eig=20, k=12, refine="zoomout", zoomout_k_max=20)
    res = matcher.match(T, S)
    assert res.C.shape == (20, 20) and res.extras["C_initial"].shape == (12, 12)
    assert np.mean(res.t2s == perm) > 0.99


def test_a_large_feature_weight_makes_the_point_map_the_features_nearest_neighbours(surface):
    """``feature_weight``: the learned features join the point-map embedding. Weighted far above the
    spectral and extrinsic channels they decide every match, so the final map is the features'
    nearest-neighbour map; at weight 0 the refined map is a different one on a deformed copy."""
    from kneefm.models.deep_fmap import feature_pointmap, pair_feature_channels

    T, v, f = surface
    x = v / np.ptp(v, axis=0).max()
    v2, f2, _ = permuted_copy(v * (1.0 + 0.15 * np.c_[np.sin(3 * x[:, 1]), np.cos(2 * x[:, 0]), 0 * x[:, 2]]), f, seed=8)
    S = make(v2, f2, k=20)
    torch.manual_seed(0)
    net = DeepFMapNet(input_width(INPUTS), width=16, out_dim=16, n_blocks=2)
    maps = {}
    for w in (0.0, 1e4):
        matcher = DeepFMapMatcher(net, INPUTS, TemplateFrame.of(T), k_eig=20, k=12, feature_weight=w)
        res = matcher.match(T, S)
        maps[w] = res.t2s
    with torch.no_grad():
        F_T = net.eval().features(matcher.prepare(T, np.eye(4)))
        F_S = net.features(matcher.prepare(S, invert_rigid(res.extras["transform"])))
    by_features = feature_pointmap(F_T, F_S)
    assert np.mean(maps[1e4] == by_features) > 0.99
    assert np.mean(maps[0.0] == by_features) < 0.9
    # the channels' scale: unit rows times weight * sqrt(k / area)
    ch_T, ch_S = pair_feature_channels(F_T, F_S, T, S, 12, 2.0)
    np.testing.assert_allclose(np.linalg.norm(ch_T, axis=1), 2.0 * np.sqrt(12 / T.area), rtol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(ch_S, axis=1), 2.0 * np.sqrt(12 / S.area), rtol=1e-6)
    with pytest.raises(KneeFMError, match="feature_weight"):
        DeepFMapMatcher(net, INPUTS, TemplateFrame.of(T), k_eig=20, k=12, feature_weight=-1.0)


def test_feature_dims_keep_the_distances_of_the_joint_principal_axes(surface):
    """``pair_feature_channels(dims=...)``: unit features spanning 4 of 16 dimensions keep every
    template-subject distance on 4 axes (brute-force distances; the two shapes scaled
    differently), lose exactly the discarded part on 2, and ``dims`` >= the channel count is the
    uncompressed map."""
    from scipy.spatial.distance import cdist

    from kneefm.models.deep_fmap import pair_feature_channels

    T, v, f = surface
    S = make(v * 1.1, f, k=12)
    rng = np.random.default_rng(3)
    basis = np.linalg.qr(rng.standard_normal((16, 3)))[0].T                    # (3, 16) orthonormal rows
    offset = rng.standard_normal(16)

    def unit_features(n):       # unit rows of a 3-dim affine subspace: in a 4-dim linear one
        X = offset + rng.standard_normal((n, 3)) @ basis
        return X / np.linalg.norm(X, axis=1, keepdims=True)

    F_T, F_S = torch.tensor(unit_features(T.n_verts)), torch.tensor(unit_features(S.n_verts))
    full_T, full_S = pair_feature_channels(F_T, F_S, T, S, 12, 1.0)
    np.testing.assert_allclose(full_T, np.sqrt(12 / T.area) * F_T.numpy(), rtol=1e-12)
    np.testing.assert_allclose(full_S, np.sqrt(12 / S.area) * F_S.numpy(), rtol=1e-12)
    kept_T, kept_S = pair_feature_channels(F_T, F_S, T, S, 12, 1.0, dims=4)
    assert kept_T.shape == (T.n_verts, 4) and kept_S.shape == (S.n_verts, 4)
    # the scaled rows of both shapes lie in a 4-dim linear space: their centred stack has rank <= 4
    np.testing.assert_allclose(cdist(kept_T, kept_S), cdist(full_T, full_S), atol=1e-9 * np.abs(full_T).max())
    np.testing.assert_allclose(cdist(kept_T, kept_T), cdist(full_T, full_T), atol=1e-9 * np.abs(full_T).max())
    same_T, same_S = pair_feature_channels(F_T, F_S, T, S, 12, 1.0, dims=64)
    np.testing.assert_array_equal(same_T, full_T)
    np.testing.assert_array_equal(same_S, full_S)
    # two axes: each squared distance to the stack's centroid drops by exactly the discarded part
    two_T, _ = pair_feature_channels(F_T, F_S, T, S, 12, 1.0, dims=2)
    X = np.concatenate([full_T, full_S])
    centred = full_T - X.mean(axis=0)
    rest = centred @ np.linalg.svd(X - X.mean(axis=0), full_matrices=False)[2][2:].T
    np.testing.assert_allclose(np.sum(two_T ** 2, axis=1), np.sum(centred ** 2, axis=1) - np.sum(rest ** 2, axis=1),
                               atol=1e-9 * np.sum(centred ** 2, axis=1).max())
    assert np.sum(rest ** 2) > 1e-3 * np.sum(centred ** 2)          # two axes do discard something
    with pytest.raises(KneeFMError, match="feature_dims"):
        pair_feature_channels(F_T, F_S, T, S, 12, 1.0, dims=0)
    with pytest.raises(KneeFMError, match="feature_dims"):
        DeepFMapMatcher(DeepFMapNet(input_width(INPUTS), width=8, out_dim=8, n_blocks=1), INPUTS,
                        TemplateFrame.of(T), k_eig=12, k=12, feature_weight=1.0, feature_dims=0)


def test_test_time_adaptation_lowers_the_pair_loss_and_leaves_the_network_unchanged(surface):
    T, v, f = surface
    S = make(v * np.array([1.1, 0.95, 1.0]), f, k=20)
    dt, ds, net = _deep_pair(T, S)
    loss = UnsupervisedFMapLoss()
    before = {k: p.clone() for k, p in net.state_dict().items()}
    with torch.no_grad():
        start = float(unsupervised_pair_loss(net, loss, dt, ds)[0]["total"])
    adapted = adapt_to_pair(net, loss, dt, ds, steps=15, lr=1e-2)
    with torch.no_grad():
        end = float(unsupervised_pair_loss(adapted, loss, dt, ds)[0]["total"])
    assert end < 0.8 * start
    assert all(torch.equal(before[k], p) for k, p in net.state_dict().items())   # a copy was adapted


def test_rotated_inputs_rotate_only_the_extrinsic_blocks(surface):
    from kneefm.linalg import random_rotation
    from kneefm.runs.deep_fmap import rotate_inputs

    T = surface[0]
    x = torch.as_tensor(shape_inputs(T, np.eye(4), TemplateFrame.of(T), INPUTS))
    R = random_rotation(np.random.default_rng(0), 10.0)
    assert np.degrees(np.arccos((np.trace(R) - 1) / 2)) <= 10.0 + 1e-9
    y = rotate_inputs(x, INPUTS, R)
    Rt = torch.as_tensor(R.T, dtype=x.dtype)
    torch.testing.assert_close(y[:, :3], x[:, :3] @ Rt)
    torch.testing.assert_close(y[:, 3:6], x[:, 3:6] @ Rt)
    torch.testing.assert_close(y[:, 6:], x[:, 6:])


def test_partial_mode_applies_to_pairs_of_unequal_area_whichever_order(surface):
    """Below the area ratio the smaller shape plays the part (same terms in either order); above it
    the loss is the full-to-full one."""
    T, v, f = surface
    small = make(0.6 * v, f, k=20)                                  # area ratio 0.36
    big_d, small_d, net = _deep_pair(T, small)
    loss = UnsupervisedFMapLoss()
    with torch.no_grad():
        full = unsupervised_pair_loss(net, loss, big_d, small_d)[0]
        off = unsupervised_pair_loss(net, loss, big_d, small_d, partial_area_ratio=0.3)[0]   # 0.36 > 0.3
        a, C_ab, C_ba = unsupervised_pair_loss(net, loss, big_d, small_d, partial_area_ratio=0.8)
        b, C_ba2, C_ab2 = unsupervised_pair_loss(net, loss, small_d, big_d, partial_area_ratio=0.8)
    assert float(off["total"]) == pytest.approx(float(full["total"]))
    assert float(a["orth"]) != pytest.approx(float(full["orth"]))
    for key in ("bij", "orth", "couple", "total"):
        assert float(a[key]) == pytest.approx(float(b[key]), rel=1e-5)
    torch.testing.assert_close(C_ab, C_ab2)          # maps come back in the caller's order
    torch.testing.assert_close(C_ba, C_ba2)


def test_a_checkpoint_from_before_the_data_term_choice_keeps_its_point_to_point_fit(surface):
    from kneefm.runs.deep_fmap import matcher_config, matcher_from_config

    shape, _, _ = surface
    net = DeepFMapNet(input_width(("xyz",)), width=8, out_dim=8, n_blocks=1)
    config = matcher_config(net, ("xyz",), TemplateFrame.of(shape), 10, "fmap", 0, 1e-3, {}, None, None,
                            {"k": 10, "deform_basis": 10})
    assert matcher_from_config(net, config).deform["data_term"] == "point"     # what it was fitted with
    config["fm_params"]["deform_data_term"] = "plane"
    assert matcher_from_config(net, config).deform["data_term"] == "plane"
    config["fm_params"] = {"k": 10}                                           # no fit: the default stays
    assert matcher_from_config(net, config).deform["data_term"] == "plane"
