"""kneefm.linalg.thin_svd: a drop-in SVD that survives LAPACK gesdd non-convergence."""

from pathlib import Path

import numpy as np
import pytest

from kneefm.correspondence.fmap_solvers import nearest_orthogonal
from kneefm.linalg import thin_svd

FIXTURE = Path(__file__).parent / "fixtures" / "gesdd_nonconvergence_35x35.npy"


@pytest.mark.parametrize("shape", [(35, 35), (40, 12), (7, 19)])
def test_thin_svd_reconstructs(shape):
    K = np.random.default_rng(0).normal(size=shape)
    U, s, Vt = thin_svd(K)
    r = min(shape)
    assert U.shape == (shape[0], r) and s.shape == (r,) and Vt.shape == (r, shape[1])
    assert np.allclose((U * s) @ Vt, K, atol=1e-12)
    assert np.allclose(U.T @ U, np.eye(r), atol=1e-12) and np.all(np.diff(s) <= 0)


def test_matrix_on_which_numpy_gesdd_failed():
    """A near-orthogonal functional-map iterate (singular values 1.000-1.003) from the phantom on
    which np.linalg.svd raised "SVD did not converge" (single-threaded OpenBLAS)."""
    K = np.load(FIXTURE)
    U, s, Vt = thin_svd(K)
    assert np.allclose((U * s) @ Vt, K, atol=1e-12) and 1.0 - 1e-9 < s.min() <= s.max() < 1.01
    Q = nearest_orthogonal(K)
    assert np.allclose(Q.T @ Q, np.eye(35), atol=1e-12)
    assert np.linalg.norm(Q - K) <= np.linalg.norm(K - np.eye(35)) + 1e-12   # the polar factor is closest


def test_non_finite_input_still_fails():
    K = np.eye(4)
    K[1, 2] = np.nan
    with pytest.raises(np.linalg.LinAlgError):
        thin_svd(K)


def test_axis_angle_rotation_is_rodrigues_and_random_rotation_is_bounded():
    from kneefm.linalg import axis_angle_rotation, random_rotation

    R = axis_angle_rotation([0.0, 0.0, 2.0], np.pi / 2)            # a quarter turn about z
    np.testing.assert_allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    rng = np.random.default_rng(0)
    for _ in range(20):
        Q = random_rotation(rng, 30.0)
        np.testing.assert_allclose(Q @ Q.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(Q) > 0 and np.degrees(np.arccos((np.trace(Q) - 1) / 2)) <= 30.0 + 1e-9
