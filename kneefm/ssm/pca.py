"""Principal component analysis of shape vectors (the point distribution model).

Data matrix ``X`` (N, d) has one flattened shape per row (``d = 3n``, per vertex x, y, z).
With the centred matrix ``L = X - 1 mean^T = U S V^T`` (thin SVD), the modes are the columns of
``P = V[:, :c]`` (orthonormal), the eigenvalues of the sample covariance ``L^T L / (N - 1)`` are
``lambda = s^2 / (N - 1)`` and the training scores are ``B = L P = U S``. ``c`` is the smallest count
whose cumulative eigenvalue sum reaches ``variance`` (98 % by default) of the total, or ``n_modes``.

For N << d the thin SVD is computed from the N x N Gram matrix ``G = L L^T = U S^2 U^T`` and
``V = L^T U S^-1`` (cost O(N^2 d) instead of a LAPACK SVD of an N x d matrix). Singular values below
``sqrt(N * eps) * s_max`` are at the Gram matrix's round-off level and are dropped.

Shapes:
    data (N, d) -> mean (d,), modes (d, c), eigenvalues (c,), scores (N, c).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kneefm.errors import KneeFMError


@dataclass
class PCAResult:
    mean: np.ndarray            # (d,)
    modes: np.ndarray           # (d, c), orthonormal columns
    eigenvalues: np.ndarray     # (c,), descending, s^2 / (N - 1)
    scores: np.ndarray          # (N, c) training coefficients L @ modes
    total_variance: float       # sum of all eigenvalues (trace of the sample covariance)
    all_eigenvalues: np.ndarray  # (r,) every nonzero eigenvalue (for compactness curves)

    @property
    def n_modes(self) -> int:
        return self.modes.shape[1]


def thin_svd(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thin SVD ``matrix = U diag(s) Vt`` of numerical rank r, s descending.

    Uses the Gram matrix of the shorter side (see module docstring); exact for the retained rank
    up to round-off.

    Shapes: matrix (m, d) -> U (m, r), s (r,), Vt (r, d).
    """
    a = np.asarray(matrix, dtype=np.float64)
    m, d = a.shape
    transpose = m > d
    if transpose:
        a = a.T
        m, d = d, m
    gram = a @ a.T
    w, u = np.linalg.eigh(gram)
    w, u = w[::-1], u[:, ::-1]
    wmax = w[0] if len(w) and w[0] > 0 else 0.0
    keep = w > max(m, 1) * np.finfo(float).eps * wmax * 10 if wmax > 0 else np.zeros(len(w), bool)
    u, s = u[:, keep], np.sqrt(w[keep])
    vt = (u.T @ a) / s[:, None]
    if transpose:
        return vt.T, s, u.T
    return u, s, vt


def n_modes_for_variance(eigenvalues: np.ndarray, variance: float, total: float | None = None) -> int:
    """Smallest c with ``sum(eigenvalues[:c]) >= variance * total`` (total defaults to their sum)."""
    if not 0 < variance <= 1:
        raise KneeFMError(f"variance fraction must be in (0, 1], got {variance}")
    ev = np.asarray(eigenvalues, dtype=np.float64)
    total = float(ev.sum()) if total is None else float(total)
    if total <= 0:
        return 0
    cum = np.cumsum(ev) / total
    return int(min(np.searchsorted(cum, variance - 1e-12) + 1, len(ev)))


def pca(data: np.ndarray, variance: float = 0.98, n_modes: int | None = None,
        mean: np.ndarray | None = None) -> PCAResult:
    """PCA of the rows of ``data`` keeping ``variance`` of the total variance or exactly ``n_modes``.

    ``mean`` overrides the row mean used for centring (e.g. the mean of a low-rank RPCA part).
    Raises :class:`KneeFMError` for NaNs, fewer than 2 rows, or more modes than the N - 1 the
    data support.

    Shapes: data (N, d) -> :class:`PCAResult`.
    """
    x = np.asarray(data, dtype=np.float64)
    if x.ndim != 2:
        raise KneeFMError(f"PCA data must be a 2-D (N, d) matrix, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise KneeFMError("PCA data contain NaN or inf")
    n = x.shape[0]
    if n < 2:
        raise KneeFMError(f"PCA needs at least 2 shapes, got {n}")
    mu = x.mean(0) if mean is None else np.asarray(mean, dtype=np.float64)
    centred = x - mu
    u, s, vt = thin_svd(centred)
    ev = s ** 2 / (n - 1)
    total = float(np.einsum("ij,ij->", centred, centred) / (n - 1))
    if n_modes is not None:
        if n_modes < 1:
            raise KneeFMError(f"n_modes must be >= 1, got {n_modes}")
        if n_modes > len(s):
            raise KneeFMError(f"requested {n_modes} modes but {n} shapes support at most {len(s)} "
                              f"(N - 1 = {n - 1} for centred data); use fewer modes or more subjects")
        c = n_modes
    else:
        c = max(n_modes_for_variance(ev, variance, total), 1) if len(s) else 0
        if c == 0:
            raise KneeFMError("all shapes are identical: no variance to model")
    return PCAResult(mu, vt[:c].T.copy(), ev[:c].copy(), u[:, :c] * s[:c], total, ev.copy())
