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
