"""Robust PCA by principal component pursuit (Candès, Li, Ma & Wright 2011).

Solves ``min ||L||_* + lam ||S||_1  s.t.  D = L + S`` with the inexact augmented Lagrange multiplier
method (Lin, Chen & Ma 2010, Algorithm 5):

    Y_0 = D / J(D),  J(D) = max(||D||_2, ||D||_inf / lam),  mu_0 = 1.25 / ||D||_2,  S_0 = 0
    L_{k+1} = SVT_{1/mu_k}(D - S_k + Y_k / mu_k)         (singular value thresholding)
    S_{k+1} = shrink_{lam/mu_k}(D - L_{k+1} + Y_k / mu_k) (entrywise soft thresholding)
    Y_{k+1} = Y_k + mu_k (D - L_{k+1} - S_{k+1}),  mu_{k+1} = min(rho mu_k, 1e7 mu_0)

stopping when ``||D - L - S||_F / ||D||_F < tol`` (1e-7). ``lam = 1 / sqrt(max(m, n))`` by default.

SVT of the N x d iterate ``M = U S V^T`` uses the N x N Gram matrix: ``SVT_tau(M) = U_k diag(1 -
tau / s_k) U_k^T M`` over the singular values ``s_k > tau`` — O(N^2 d) per iteration, no d x d work.

The RPCA shape model (:func:`robust_pca`) runs PCP on the data centred by the column-wise median
(a robust location; the median is added back to ``L``) and then ordinary PCA of the low-rank part.

Shapes:
    D (m, n) -> L (m, n), S (m, n).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kneefm.errors import KneeFMError
from kneefm.ssm.pca import PCAResult, pca


@dataclass
class PCPResult:
    low_rank: np.ndarray   # (m, n)
    sparse: np.ndarray     # (m, n)
    n_iter: int
    converged: bool
    rank: int              # rank of the last SVT
    residual: float        # ||D - L - S||_F / ||D||_F


def singular_value_threshold(matrix: np.ndarray, tau: float) -> tuple[np.ndarray, int]:
    """``U max(S - tau, 0) V^T`` for a wide matrix (rows <= columns), via its Gram matrix.

    Shapes: matrix (m, n) with m <= n -> (m, n), rank of the result.
    """
    gram = matrix @ matrix.T
    w, u = np.linalg.eigh(gram)
    s = np.sqrt(np.clip(w, 0.0, None))
    keep = s > tau
    if not keep.any():
        return np.zeros_like(matrix), 0
    uk = u[:, keep]
    shrink = 1.0 - tau / s[keep]
    return (uk * shrink) @ (uk.T @ matrix), int(keep.sum())


def soft_threshold(x: np.ndarray, tau: float) -> np.ndarray:
    """Entrywise ``sign(x) max(|x| - tau, 0)`` (computed as ``x - clip(x, -tau, tau)``)."""
    return x - np.clip(x, -tau, tau)


def principal_component_pursuit(data: np.ndarray, lam: float | None = None, tol: float = 1e-7,
                                max_iter: int = 500, rho: float = 1.5, mu: float | None = None
                                ) -> PCPResult:
    """Low-rank + sparse decomposition ``D = L + S`` by inexact ALM (see module docstring).

    Shapes: data (m, n) -> :class:`PCPResult` with low_rank, sparse (m, n).
    """
    d = np.asarray(data, dtype=np.float64)
    if d.ndim != 2 or d.size == 0:
        raise KneeFMError(f"RPCA data must be a non-empty 2-D matrix, got shape {d.shape}")
    if not np.isfinite(d).all():
        raise KneeFMError("RPCA data contain NaN or inf")
    if rho <= 1:
        raise KneeFMError(f"rho must be > 1, got {rho}")
    transpose = d.shape[0] > d.shape[1]
    if transpose:
        d = d.T
    m, n = d.shape
    lam = 1.0 / np.sqrt(max(m, n)) if lam is None else float(lam)
    norm_fro = np.linalg.norm(d)
    if norm_fro == 0:
        z = np.zeros_like(d)
        return PCPResult(z, z.copy(), 0, True, 0, 0.0)
    norm2 = float(np.sqrt(max(np.linalg.eigvalsh(d @ d.T)[-1], 0.0)))
    y = d / max(norm2, np.abs(d).max() / lam)
    mu = 1.25 / norm2 if mu is None else float(mu)
    mu_bar = mu * 1e7
    s = np.zeros_like(d)
    low = np.zeros_like(d)
    converged, rank, err, it = False, 0, np.inf, 0
    for it in range(1, max_iter + 1):
        y_mu = y / mu
        work = d - s
        work += y_mu
        low, rank = singular_value_threshold(work, 1.0 / mu)
        np.subtract(d, low, out=work)
        work += y_mu                              # d - L + Y / mu
        s = soft_threshold(work, lam / mu)
        z = work
        z -= y_mu
        z -= s                                    # d - L - S
        y += mu * z
        mu = min(mu * rho, mu_bar)
        err = np.linalg.norm(z) / norm_fro
        if err < tol:
            converged = True
            break
    if transpose:
        low, s = low.T, s.T
    return PCPResult(low, s, it, converged, rank, float(err))


def robust_low_rank(data: np.ndarray, lam: float | None = None, tol: float = 1e-7, max_iter: int = 500
                    ) -> tuple[np.ndarray, PCPResult]:
    """Low-rank part of the shapes: PCP of the median-centred data, median added back.

    Shapes: data (N, d) -> low-rank shapes (N, d), :class:`PCPResult` (its ``low_rank`` uncentred too).
    """
    x = np.asarray(data, dtype=np.float64)
    if x.ndim != 2:
        raise KneeFMError(f"RPCA data must be a 2-D (N, d) matrix, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise KneeFMError("RPCA data contain NaN or inf")
    med = np.median(x, axis=0)
    res = principal_component_pursuit(x - med, lam=lam, tol=tol, max_iter=max_iter)
    res.low_rank += med
    return res.low_rank, res


def robust_pca(data: np.ndarray, variance: float = 0.98, n_modes: int | None = None,
               lam: float | None = None, tol: float = 1e-7, max_iter: int = 500
               ) -> tuple[PCAResult, PCPResult]:
    """RPCA shape model: :func:`robust_low_rank`, then PCA of the low-rank part.

    Shapes: data (N, d) -> (:class:`PCAResult` of the low-rank shapes, :class:`PCPResult`).
    """
    low, res = robust_low_rank(data, lam=lam, tol=tol, max_iter=max_iter)
    return pca(low, variance=variance, n_modes=n_modes), res
