"""Inter-structure weight matrices for multi-structure models (Sec. 2.2).

Row k of the (m, m) matrix is the diagonal of ``Omega_k`` of the model of structure k, one value
per structure (replicated over that structure's coordinates by :func:`coordinate_weights`):

- ``pdm``: all ones — one joint point distribution model of all structures (Omega = I);
- ``independent``: identity — each structure modelled alone (Omega_k = delta_k);
- ``somos``: mean canonical correlations from :func:`kneefm.ssm.cca.structure_correlations`
  (w_kk = 1), the Soft Multi-Organ Shape model of Cerrolaza et al. 2016.

Shapes: -> (m, m); coordinate_weights -> (3n,).
"""

from __future__ import annotations

import numpy as np

from kneefm.errors import KneeFMError

SCHEMES = ("pdm", "independent", "somos")


def weight_matrix(scheme: str, n_structures: int, correlations: np.ndarray | None = None) -> np.ndarray:
    """The (m, m) weight matrix of a scheme; ``correlations`` is required for "somos"."""
    if scheme == "pdm":
        return np.ones((n_structures, n_structures))
    if scheme == "independent":
        return np.eye(n_structures)
    if scheme == "somos":
        if correlations is None:
            raise KneeFMError("the 'somos' scheme needs the CCA correlation matrix")
        w = np.asarray(correlations, dtype=np.float64)
        if w.shape != (n_structures, n_structures):
            raise KneeFMError(f"correlation matrix must be ({n_structures}, {n_structures}), got {w.shape}")
        if not np.isfinite(w).all() or (w < -1e-9).any() or (w > 1 + 1e-9).any():
            raise KneeFMError("correlation weights must be finite and in [0, 1]")
        w = np.clip(w, 0.0, 1.0)
        np.fill_diagonal(w, 1.0)
        return w
    raise KneeFMError(f"unknown weighting scheme {scheme!r}; choose from {SCHEMES}")


def coordinate_weights(structure_weights: dict[str, float], slices: dict[str, slice]) -> np.ndarray:
    """Replicate per-structure weights over every coordinate of each structure's vertices.

    Shapes: {name: w}, {name: vertex-row slice} -> (3n,).
    """
    n = max(sl.stop for sl in slices.values())
    out = np.zeros(3 * n)
    for s, sl in slices.items():
        if s not in structure_weights:
            raise KneeFMError(f"no weight given for structure {s}")
        out[3 * sl.start:3 * sl.stop] = structure_weights[s]
    return out
