"""Canonical correlation analysis between knee structures (the SOMOS weights, the paper's Fig. 4).

For centred ``X`` (N, p), ``Y`` (N, q) with covariances ``Cxx, Cyy, Cxy`` the canonical
correlations are the singular values ``rho_1 >= ... >= rho_k`` (k = min(p, q)) of
``K = Cxx^{-1/2} Cxy Cyy^{-1/2} = A diag(rho) B^T``; the canonical weights are
``a = Cxx^{-1/2} A``, ``b = Cyy^{-1/2} B``.

Regularised CCA (ridge on the within-set covariances, r in [0, 1]):
``Cxx(r) = (1 - r) Cxx + r (tr Cxx / p) I`` (shrinkage towards a scale-matched identity, so r is
unit-free), likewise ``Cyy``. With few subjects (p + q close to N) unregularised canonical
correlations inflate towards 1. For r > 0 the reported correlation of mode k is the sample
correlation of the variates ``X a_k`` and ``Y b_k`` (so it stays in [0, 1]); at r = 0 this is rho_k.

Structure weights (Cerrolaza et al. 2016): per structure, PCA of its flattened coordinates keeping
95 % of the variance; ``w_ij`` = mean canonical correlation over all k modes between the score
sets of structures i and j; ``w_ii = 1``.

Singular within-set covariance with r = 0 raises :class:`KneeFMError` (use reg > 0 or fewer
dimensions); PCA scores never have one (their covariance is diagonal and positive).

Shapes:
    x (N, p), y (N, q) -> correlations (k,), x_weights (p, k), y_weights (q, k);
    shapes (N, n, 3), slices {name: rows} -> (m, m) matrix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kneefm.errors import KneeFMError
from kneefm.ssm.pca import pca


@dataclass
class CCAResult:
    correlations: np.ndarray  # (k,), descending
    x_weights: np.ndarray     # (p, k)
    y_weights: np.ndarray     # (q, k)


def _inv_sqrt(cov: np.ndarray, name: str) -> np.ndarray:
    w, v = np.linalg.eigh(cov)
    if w[-1] <= 0 or w[0] <= 1e-12 * w[-1]:
        rank = int((w > 1e-12 * max(w[-1], 0)).sum())
        raise KneeFMError(f"within-set covariance of {name} is singular (rank {rank} < {len(w)}): "
                          "reduce its dimension (PCA scores) or use a regularised CCA (reg > 0)")
    return (v / np.sqrt(w)) @ v.T


def _shrink(cov: np.ndarray, reg: float) -> np.ndarray:
    p = cov.shape[0]
    return (1 - reg) * cov + reg * (np.trace(cov) / p) * np.eye(p)


def canonical_correlations(x: np.ndarray, y: np.ndarray, reg: float = 0.0) -> CCAResult:
    """(Regularised) CCA of two sets of variables observed on the same N samples.

    Shapes: x (N, p), y (N, q) -> :class:`CCAResult` with k = min(p, q) modes.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.ndim != 2 or y.ndim != 2 or x.shape[0] != y.shape[0]:
        raise KneeFMError(f"CCA needs (N, p) and (N, q) arrays with the same N, got {x.shape}, {y.shape}")
    if x.shape[0] < 2:
        raise KneeFMError("CCA needs at least 2 samples")
    if not 0 <= reg <= 1:
        raise KneeFMError(f"CCA regularisation must be in [0, 1], got {reg}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise KneeFMError("CCA inputs contain NaN or inf")
    n = x.shape[0]
    x = x - x.mean(0)
    y = y - y.mean(0)
    cxx, cyy, cxy = x.T @ x / (n - 1), y.T @ y / (n - 1), x.T @ y / (n - 1)
    cxx_r, cyy_r = _shrink(cxx, reg), _shrink(cyy, reg)
    ix, iy = _inv_sqrt(cxx_r, "X"), _inv_sqrt(cyy_r, "Y")
    a, rho, bt = np.linalg.svd(ix @ cxy @ iy, full_matrices=False)
    k = min(x.shape[1], y.shape[1])
    wa, wb = ix @ a[:, :k], iy @ bt[:k].T
    if reg > 0:
        num = np.einsum("pk,pq,qk->k", wa, cxy, wb)
        den = np.sqrt(np.einsum("pk,pq,qk->k", wa, cxx, wa) * np.einsum("pk,pq,qk->k", wb, cyy, wb))
        rho = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
        order = np.argsort(-rho)
        rho, wa, wb = rho[order], wa[:, order], wb[:, order]
    return CCAResult(np.clip(rho[:k], 0.0, 1.0), wa, wb)


def structure_scores(shapes: np.ndarray, slices: dict[str, slice], variance: float = 0.95
                     ) -> dict[str, np.ndarray]:
    """Per-structure PCA scores keeping ``variance`` of that structure's variance.

    Shapes: shapes (N, n, 3) -> {name: (N, p_name)}.
    """
    x = np.asarray(shapes, dtype=np.float64)
    return {s: pca(x[:, sl].reshape(len(x), -1), variance=variance).scores for s, sl in slices.items()}


def structure_correlations(shapes: np.ndarray, slices: dict[str, slice], variance: float = 0.95,
                           reg: float = 0.0) -> np.ndarray:
    """Matrix of mean canonical correlations between every pair of structures (w_ii = 1).

    Shapes: shapes (N, n, 3), slices of m structures -> (m, m) symmetric, entries in [0, 1],
    rows / columns in the order of ``slices``.
    """
    scores = structure_scores(shapes, slices, variance)
    names = list(slices)
    w = np.eye(len(names))
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            w[i, j] = w[j, i] = canonical_correlations(scores[names[i]], scores[names[j]], reg).correlations.mean()
    return w
