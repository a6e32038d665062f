"""Posterior shape model in closed form (Albrecht et al. 2013; Lüthi et al. 2018, GP regression).

Prior. The PCA model is a Gaussian process on the 3n coordinates with low-rank covariance:
``x = mu + P b``, ``b ~ N(0, Lambda)``, so ``x ~ N(mu, K)`` with ``K = P Lambda P^T``.

Observations. Coordinates ``o`` (the rows of the observed structures, in the model frame) are
seen with noise: ``y_o = x_o + eps``, ``eps ~ N(0, sigma^2 Omega_o^{-1})`` (``Omega`` the model's
coordinate weights; identity for a PDM, so isotropic noise of variance ``sigma^2`` mm^2).

Posterior (Gaussian conditioning, in the coefficient space, with ``A = Omega_o^{1/2} P_o``,
``z = Omega_o^{1/2} (y_o - mu_o)``)::

    Sigma_b = sigma^2 (A^T A + sigma^2 Lambda^{-1})^{-1}
    b_bar   = (A^T A + sigma^2 Lambda^{-1})^{-1} A^T z
    x | y_o ~ N(mu + P b_bar,  P Sigma_b P^T)

Equivalently, in GP-regression form (Woodbury; used as the brute-force reference in the tests),
for ``Omega = I``::

    mean = mu + K_{:,o} (K_oo + sigma^2 I)^{-1} (y_o - mu_o)
    cov  = K - K_{:,o} (K_oo + sigma^2 I)^{-1} K_{o,:}

``b_bar`` is exactly the regularised MAP fit of :func:`kneefm.ssm.fit_shape` (``form="map"``)
with ``reg_weight = sigma^2``: the MAP estimate of a Gaussian posterior is its mean. ``sigma^2 ->
0`` gives the exact (least-squares / minimum-norm) fit when ``A`` has full column rank.

The full 3n x 3n covariance is never formed: per-vertex 3 x 3 blocks ``P_i Sigma_b P_i^T`` are
computed for the requested vertices.

Shapes:
    target (n_obs, 3) or (n, 3) model-frame points; b_bar (c,), cov_b (c, c);
    mean (n, 3); vertex_cov (n, 3, 3); vertex_std (n,) = sqrt(trace of each 3 x 3 block).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kneefm.errors import KneeFMError
from kneefm.ssm.fitting import observed_system
from kneefm.ssm.model import ShapeModel


@dataclass
class PosteriorShape:
    """Gaussian posterior of a shape model given observed rows (see the module docstring)."""

    model: ShapeModel
    b_mean: np.ndarray      # (c,)
    b_cov: np.ndarray       # (c, c)
    noise_var: float

    @property
    def mean(self) -> np.ndarray:
        """Posterior mean shape ``mu + P b_bar``. Shapes: (n, 3)."""
        return self.model.instance(self.b_mean)

    def vertex_covariances(self, rows=None) -> np.ndarray:
        """3 x 3 posterior covariance of each vertex, ``P_i Sigma_b P_i^T``. Shapes: -> (k, 3, 3)."""
        rows = np.arange(self.model.n_points) if rows is None else np.asarray(rows)
        c = len(self.b_mean)
        p = self.model.modes[:, :c].reshape(self.model.n_points, 3, c)[rows]      # (k, 3, c)
        return np.einsum("kic,cd,kjd->kij", p, self.b_cov, p, optimize=True)

    def vertex_std(self, rows=None) -> np.ndarray:
        """``sqrt(trace cov_i)`` (mm): the RMS posterior uncertainty of each vertex. Shapes: (k,)."""
        rows = np.arange(self.model.n_points) if rows is None else np.asarray(rows)
        c = len(self.b_mean)
        p = self.model.modes[:, :c].reshape(self.model.n_points, 3, c)[rows]
        return np.sqrt(np.maximum(np.einsum("kic,cd,kid->k", p, self.b_cov, p, optimize=True), 0.0))

    def sample(self, n: int, rng=None) -> np.ndarray:
        """Draws from the posterior. Shapes: -> (n, n_points, 3)."""
        rng = np.random.default_rng(rng)
        w, v = np.linalg.eigh(self.b_cov)
        z = rng.standard_normal((n, len(w))) * np.sqrt(np.maximum(w, 0.0))
        return self.model.instance(self.b_mean + z @ v.T)


def prior_vertex_std(model: ShapeModel, rows=None) -> np.ndarray:
    """Prior RMS uncertainty ``sqrt(trace P_i Lambda P_i^T)`` per vertex (mm). Shapes: (k,)."""
    rows = np.arange(model.n_points) if rows is None else np.asarray(rows)
    p = model.modes.reshape(model.n_points, 3, model.n_modes)[rows]
    return np.sqrt(np.einsum("kic,c,kic->k", p, model.eigenvalues, p))


def posterior_shape(model: ShapeModel, target: np.ndarray, observed=None, noise_var: float = 1.0,
                    n_modes: int | None = None) -> PosteriorShape:
    """Condition the model on observed structures (closed form of the module docstring).

    Args:
        model: the prior (model frame; ``target`` must be aligned to it).
        target: observed points, (n_obs, 3) in model order of ``observed``, or a full (n, 3) array
            whose observed rows are used.
        observed: structure names seen (None: all).
        noise_var: ``sigma^2`` in mm^2, > 0.
        n_modes: use the first ``n_modes`` modes (default all).
    """
    if not np.isfinite(noise_var) or noise_var <= 0:
        raise KneeFMError(f"noise_var (sigma^2, mm^2) must be a positive number, got {noise_var}")
    a, z, y, rows, c = observed_system(model, target, observed, weighted=True, n_modes=n_modes)
    lam = model.eigenvalues[:c]
    if (lam <= 0).any():
        raise KneeFMError("the posterior needs positive eigenvalues (drop zero-variance modes)")
    h = a.T @ a + noise_var * np.diag(1.0 / lam)
    h_inv = np.linalg.inv(h)
    h_inv = 0.5 * (h_inv + h_inv.T)
    b_mean = h_inv @ (a.T @ z)
    return PosteriorShape(model, b_mean, noise_var * h_inv, float(noise_var))


__all__ = ["PosteriorShape", "posterior_shape", "prior_vertex_std"]
