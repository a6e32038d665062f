import numpy as np
import pytest

from kneefm.correspondence.icp import icp_pointmap, rigid_icp, start_candidates
from kneefm.errors import KneeFMError
from synthetic import make, rotation


@pytest.mark.parametrize("angle,method", [(20.0, "point_to_plane"), (90.0, "point_to_plane"),
                                          (90.0, "point_to_point"), (160.0, "point_to_plane")])
def test_icp_recovers_rigid_motion(bumpy, angle, method):
    T, v, f = bumpy
    R, t = rotation([0.3, -1.0, 0.6], angle), np.array([25.0, -4.0, 12.0])
    S = make(v @ R.T + t, f)
    t2s, res = icp_pointmap(T, S, method=method)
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
