import numpy as np
import pytest

from kneefm.correspondence.icp import icp_pointmap, rigid_icp, rotation_angle_deg, start_candidates
from kneefm.errors import KneeFMError
from synthetic import make, rotation


@pytest.mark.parametrize("angle,method", [(20.0, "point_to_plane"), (90.0, "point_to_plane"),
                                          (90.0, "point_to_point"), (160.0, "point_to_plane")])
def test_icp_recovers_rigid_motion(bumpy, angle, method):
    T, v, f = bumpy
    R, t = rotation([0.3, -1.0, 0.6], angle), np.array([25.0, -4.0, 12.0])
    S = make(v @ R.T + t, f)
    # beyond the knee-MRI orientation prior (60°) the prior must be switched off
    t2s, res = icp_pointmap(T, S, method=method, max_rotation_deg=None if angle > 60 else 60.0)
    assert np.abs(res.transform[:3, :3] - R).max() < 1e-3
    assert np.abs(res.transform[:3, 3] - t).max() < 1e-3
    assert np.array_equal(t2s, np.arange(T.n_verts))


def test_start_candidates_are_proper_rotations(bumpy):
    P = bumpy[1]
    cands = start_candidates(P, P @ rotation([1, 0, 0], 40).T)
    assert len(cands) == 5
    assert np.allclose(cands[0][:3, :3], np.eye(3))
    for T in cands:
        assert np.isclose(np.linalg.det(T[:3, :3]), 1.0)
        assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3))


def test_icp_bad_input(bumpy):
    P = bumpy[1]
    with pytest.raises(KneeFMError, match="normals"):
        rigid_icp(P, P)
    with pytest.raises(KneeFMError, match="NaN"):
        rigid_icp(np.r_[P, [[np.nan, 0, 0]]], P, method="point_to_point")
    with pytest.raises(KneeFMError, match="unknown ICP method"):
        rigid_icp(P, P, method="affine")


def test_rotation_angle_of_known_rotations():
    for angle in (0.0, 10.0, 90.0, 179.0):
        T = np.eye(4)
        T[:3, :3] = rotation([0.2, 0.5, -1.0], angle)
        assert rotation_angle_deg(T) == pytest.approx(angle, abs=1e-6)


def test_orientation_prior_rules_out_flips_of_a_symmetric_shape():
    """An exactly symmetric ellipsoid fits equally well flipped by 180°; the prior keeps the small rotation."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=30)
    v = np.asarray(mesh.vertices) * np.array([30.0, 18.0, 3.0])  # a thin plate, like a tibial cartilage
    f = np.asarray(mesh.triangles)
    T_shape = make(v, f)
    R = rotation([0.0, 0.0, 1.0], 8.0)
    S = make(v @ R.T + np.array([2.0, -3.0, 1.0]), f)
    res = rigid_icp(T_shape.verts, S.verts, S.normals, max_rotation_deg=60.0)
    assert rotation_angle_deg(res.transform) < 20.0
    assert np.abs(res.transform[:3, :3] - R).max() < 1e-2


def test_pseudo_ground_truth_uses_one_icp_per_unordered_pair_in_both_directions(bumpy, tmp_path, monkeypatch):
    """A relabelled, rigidly moved copy: both directions must be the exact permutation and its inverse,
    from one ICP per unordered pair, and a second call must come from the cache."""
    import kneefm.runs.fmnet as fmnet_run
    from synthetic import permuted_copy

    T, v, f = bumpy
    R, t = rotation([0.2, 1.0, -0.4], 25.0), np.array([5.0, -8.0, 3.0])
    v2, f2, perm = permuted_copy(v @ R.T + t, f, seed=7)        # v2[perm[i]] = moved v[i]
    shapes = [T, make(v2, f2)]
    calls = []
    real = fmnet_run.icp_pointmap
    monkeypatch.setattr(fmnet_run, "icp_pointmap", lambda a, b: calls.append(1) or real(a, b))
    maps = fmnet_run.icp_pseudo_ground_truth(shapes, [(0, 1), (1, 0)], tmp_path)
    assert len(calls) == 1
    assert np.array_equal(maps[(0, 1)], perm)
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(len(perm))
    assert np.array_equal(maps[(1, 0)], inverse)
    again = fmnet_run.icp_pseudo_ground_truth(shapes, [(1, 0)], tmp_path)   # same unordered pair: cached
    assert len(calls) == 1 and list(again) == [(1, 0)]
    assert np.array_equal(again[(1, 0)], inverse)
