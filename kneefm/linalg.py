"""Dense linear algebra helpers shared by the math layer."""

from __future__ import annotations

import numpy as np


def thin_svd(K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thin SVD ``K = U diag(s) Vt`` that does not fail on benign matrices.

    NumPy uses LAPACK's divide-and-conquer ``gesdd``, which can report "SVD did not converge"
    on perfectly well-conditioned input (seen on a 35×35 near-orthogonal functional map, singular
    values 1.000–1.003, with single-threaded OpenBLAS); the QR-iteration driver ``gesvd`` is then
    used instead. Non-finite input is an error either way.

    Shapes:
        K (m, n) -> U (m, r), s (r,), Vt (r, n) with r = min(m, n).
    """
    try:
        return np.linalg.svd(K, full_matrices=False)
    except np.linalg.LinAlgError:
        if not np.all(np.isfinite(K)):
            raise
        import scipy.linalg

        return scipy.linalg.svd(K, full_matrices=False, lapack_driver="gesvd")


def axis_angle_rotation(axis, angle_rad: float) -> np.ndarray:
    """Rotation ``(3, 3)`` by ``angle_rad`` about ``axis`` (normalised here), by Rodrigues' formula
    ``R = I + sin(a) K + (1 - cos(a)) K²``, ``K`` the cross-product matrix of the unit axis."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * K + (1 - np.cos(angle_rad)) * K @ K


def random_rotation(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    """A rotation ``(3, 3)`` about a uniformly random axis by an angle uniform in ``[0, max_deg]``
    (draws: ``rng.normal(size=3)``, then ``rng.uniform``)."""
    axis = rng.normal(size=3)
    return axis_angle_rotation(axis, np.radians(rng.uniform(0.0, max_deg)))
