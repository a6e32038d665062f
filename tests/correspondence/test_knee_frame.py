"""The knee frame: the two knees' alignment, and rigid ICP started from it."""

import dataclasses
import logging

import numpy as np
import pytest

from kneefm.correspondence import knee_frame
from kneefm.correspondence.icp import rigid_icp, rotation_angle_deg, shape_icp
from kneefm.correspondence.knee_frame import knee_alignment, start_rotation
from kneefm.errors import KneeFMError
from kneefm.geometry.knee_anchor import sample_anchor_points
from tests.helpers.meshes import bumpy_surface, decimate, make, rotation


def _knee_like(rng) -> np.ndarray:
    """Two unequal bumpy blobs one above the other: an asymmetric cloud with distinct principal axes."""
    v, _ = bumpy_surface(resolution=30, seed=4, radii=(30.0, 22.0, 14.0))
    w, _ = bumpy_surface(resolution=30, seed=5, radii=(26.0, 18.0, 12.0))
    return np.concatenate([v, w + [0.0, 0.0, 45.0]])


@pytest.mark.parametrize("angle", [15.0, 95.0, 170.0])
def test_knee_alignment_recovers_a_rigid_motion_of_any_angle(angle):
    rng = np.random.default_rng(0)
    A = sample_anchor_points(_knee_like(rng), 800)
    R = rotation([0.3, 1.0, -0.6], angle)
    t = np.array([20.0, -35.0, 8.0])
    T = knee_alignment(A, A @ R.T + t)
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-6)
    np.testing.assert_allclose(T[:3, 3], t, atol=1e-4)


def test_knee_alignment_is_memoised_per_pair():
    A = sample_anchor_points(_knee_like(np.random.default_rng(1)), 400)
    knee_frame._ALIGNMENTS.clear()
    first = knee_alignment(A, A + 1.0)
    assert len(knee_frame._ALIGNMENTS) == 1
    assert np.array_equal(first, knee_alignment(A, A + 1.0)) and len(knee_frame._ALIGNMENTS) == 1


def test_rigid_icp_from_a_start_rotation_is_the_icp_of_the_turned_source():
    """Start 0 from R0 (centroids aligned) gives the transform of the identity start on the source
    turned by R0 about its centroid, composed with that turn; the rotation cap is measured from R0."""
    v, f = bumpy_surface(resolution=40, seed=2)
    src, _ = decimate(v, f, 3000)
    dst = src @ rotation([1.0, 0.2, 0.1], 70.0).T + 5.0
    R0 = rotation([1.0, 0.2, 0.1], 65.0)
    res = rigid_icp(src, dst, start_rotation=R0, candidates="identity")
    assert rotation_angle_deg(res.transform) > 60.0          # beyond the 60° cap from the identity: allowed from R0
    c = src.mean(0)
    P = np.eye(4)
    P[:3, :3], P[:3, 3] = R0, c - R0 @ c
    turned = rigid_icp(src @ R0.T + P[:3, 3], dst, candidates="identity")
    np.testing.assert_allclose(res.transform, turned.transform @ P, atol=1e-6)
    with pytest.raises(KneeFMError, match="rotation matrix"):
        rigid_icp(src, dst, start_rotation=2.0 * np.eye(3))


def _pair_with_anchors():
    v, f = bumpy_surface(resolution=40, seed=2)
    vt, ft = decimate(v, f, 3000)
    T = make(vt, ft, k=10)
    anchor = sample_anchor_points(np.concatenate([vt, vt * 0.6 + [0.0, 0.0, 40.0]]), 500)
    return dataclasses.replace(T, anchor=anchor)


def test_shape_icp_follows_a_rotated_subject_through_its_anchor():
    T = _pair_with_anchors()
    M = np.eye(4)
    M[:3, :3] = rotation([0.2, -1.0, 0.4], 120.0)
    M[:3, 3] = [30.0, 10.0, -20.0]
    S = dataclasses.replace(T, verts=T.verts @ M[:3, :3].T + M[:3, 3], normals=T.normals @ M[:3, :3].T,
                            anchor=T.anchor @ M[:3, :3].T + M[:3, 3])
    np.testing.assert_allclose(shape_icp(T, S).transform, M, atol=1e-5)
    assert rotation_angle_deg(shape_icp(T, S, align_frame="scanner").transform @ np.linalg.inv(M)) > 1.0


def test_a_shape_without_anchor_falls_back_to_the_scanner_frame_with_one_warning(caplog):
    T = _pair_with_anchors()
    bare = dataclasses.replace(T, anchor=None)
    knee_frame._WARNED.clear()
    with caplog.at_level(logging.WARNING, logger="kneefm.correspondence.knee_frame"):
        assert start_rotation(T, bare) is None
        assert start_rotation(bare, T) is None
    assert sum("scanner frame" in r.getMessage() for r in caplog.records) == 1
    assert start_rotation(T, T, "scanner") is None
    np.testing.assert_allclose(start_rotation(T, T), np.eye(3), atol=1e-9)
    with pytest.raises(KneeFMError, match="align_frame"):
        start_rotation(T, T, "world")
