"""Multi-structure shape models by the weighted generalised SVD (Sec. 2.2, Eq. 7-11, W = I).

With the centred data matrix ``L`` (N x 3n) and the coordinate weights ``Omega = diag(omega)``:

    L~ = L Omega^{1/2} = U Sigma V~^T                         (Eq. 7, thin SVD)
    V_L = Omega^{-1/2} V~,  Sigma_L = Sigma,  U_L = U           (Eq. 8-9)
    Y ~ mean + P_c b,  b = V~_c^T Omega^{1/2} (Y - mean) = P_c^T Omega (Y - mean)   (Eq. 10-11)

``P_c`` (3n x c) keeps the first c columns of ``V_L`` (98 % of the weighted variance
``||L~||_F^2 / (N - 1)``); ``lambda = s^2 / (N - 1)``; ``P^T Omega P = I``. Eq. 11 is read with
the orthonormal basis ``V~``: applying ``Omega^{1/2}`` to ``P = V_L`` would take the square root of
the weights twice (a bug of the authors' code).

Zero weights. ``Omega^{-1/2}`` is undefined where ``w_i = 0`` (the independent model, or a zero
CCA weight). We use the identity ``Omega^{-1/2} V~ = Omega^{-1/2} L~^T U Sigma^{-1}
= L^T U Sigma^{-1}``, valid for all positive weights and finite as any ``w_i -> 0``: the rows of a
zero-weight structure become the least-squares regression of its coordinates on the model's
scores. Such structures do not influence the modes, eigenvalues or (weighted) fits, but
``instance(b)`` still predicts them from the others (the independent model of FC, for instance,
carries FC's modes plus the bone shapes that co-vary with them). No epsilon clamping is used.

Models (``scheme``): ``pdm`` one model of all structures, ``independent`` / ``somos`` one model per
structure k with ``Omega_k`` from row k of :func:`kneefm.ssm.weights.weight_matrix`.

Shapes:
    shapes (N, n, 3) aligned, slices {name: vertex-row slice} -> {model name: ShapeModel}.
"""

from __future__ import annotations

import numpy as np

from kneefm.errors import KneeFMError
from kneefm.ssm.cca import structure_correlations
from kneefm.ssm.model import ShapeModel
from kneefm.ssm.pca import pca
from kneefm.ssm.rpca import robust_low_rank
from kneefm.ssm.weights import coordinate_weights, weight_matrix

PDM_NAME = "all"


def weighted_model(data: np.ndarray, slices: dict[str, slice], structure_weights: dict[str, float],
                   variance: float = 0.98, n_modes: int | None = None, faces: dict | None = None,
                   name: str = "pdm", method: str = "pca") -> ShapeModel:
    """Weighted PCA model (G-SVD, W = I) of already cleaned / aligned shape vectors.

    Shapes: data (N, 3n) or (N, n, 3), structure_weights {name: w >= 0} -> :class:`ShapeModel`.
    """
    x = np.asarray(data, dtype=np.float64)
    x = x.reshape(len(x), -1)
    omega = coordinate_weights(structure_weights, slices)
    if omega.shape[0] != x.shape[1]:
        raise KneeFMError(f"structure slices cover {omega.shape[0] // 3} vertices, data have {x.shape[1] // 3}")
    if not (omega > 0).any():
        raise KneeFMError("all structure weights are zero")
    mean = x.mean(0)
    centred = x - mean
    res = pca(centred * np.sqrt(omega), variance=variance, n_modes=n_modes, mean=np.zeros(x.shape[1]))
    s2 = res.eigenvalues * (len(x) - 1)                       # squared singular values of L~
    modes = centred.T @ (res.scores / s2)                     # L^T U Sigma^{-1}  (scores = U Sigma)
    return ShapeModel(mean, modes, res.eigenvalues, dict(slices), omega, dict(faces or {}),
                      res.total_variance, name, method)


def build_models(shapes: np.ndarray, slices: dict[str, slice], scheme: str = "pdm", method: str = "pca",
                 variance: float = 0.98, n_modes: int | None = None, faces: dict | None = None,
                 correlations: np.ndarray | None = None, cca_variance: float = 0.95, cca_reg: float = 0.0,
                 rpca_kwargs: dict | None = None) -> dict[str, ShapeModel]:
    """Build the models of a scheme from aligned shapes (e.g. GPA output).

    ``method="rpca"`` replaces the shapes by their low-rank part (:func:`robust_low_rank`) first.
    For "somos", ``correlations`` (m x m) defaults to :func:`structure_correlations` of the
    (cleaned) shapes with ``cca_variance`` / ``cca_reg``.

    Returns ``{"all": model}`` for "pdm", ``{structure: model}`` otherwise.
    """
    x = np.asarray(shapes, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 3:
        raise KneeFMError(f"shapes must be (N, n, 3), got {x.shape}")
    if method == "rpca":
        low, _ = robust_low_rank(x.reshape(len(x), -1), **(rpca_kwargs or {}))
        x = low.reshape(x.shape)
    elif method != "pca":
        raise KneeFMError(f"unknown SSM method {method!r}; choose 'pca' or 'rpca'")
    names = list(slices)
    if scheme == "pdm":
        return {PDM_NAME: weighted_model(x, slices, {s: 1.0 for s in names}, variance, n_modes, faces,
                                         "pdm", method)}
    if scheme == "somos" and correlations is None:
        correlations = structure_correlations(x, slices, cca_variance, cca_reg)
    w = weight_matrix(scheme, len(names), correlations)
    return {s: weighted_model(x, slices, dict(zip(names, w[k])), variance, n_modes, faces,
                              f"{scheme}:{s}", method) for k, s in enumerate(names)}
