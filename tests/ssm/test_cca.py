import numpy as np
import pytest

from kneefm.errors import KneeFMError
from kneefm.ssm.cca import canonical_correlations, structure_correlations


def _exact_latents(rng, n, k):
    """k centred, mutually orthogonal unit-variance columns (exact sample statistics)."""
    z = rng.normal(size=(n, k))
    z -= z.mean(0)
    q, _ = np.linalg.qr(z)
    return q * np.sqrt(n - 1)


def test_known_canonical_correlations(rng):
    rho = np.array([0.9, 0.5, 0.2])
    u = _exact_latents(rng, 200, 6)
    x_lat = u[:, :3]
    y_lat = rho * u[:, :3] + np.sqrt(1 - rho ** 2) * u[:, 3:]
    x = x_lat @ rng.normal(size=(3, 3)) + 4.0  # invertible mixing: CCA is invariant to it
    y = y_lat @ rng.normal(size=(3, 3)) - 1.0
    res = canonical_correlations(x, y)
    np.testing.assert_allclose(res.correlations, rho, atol=1e-10)
    # the weights produce variates with exactly those correlations
    cx, cy = (x - x.mean(0)) @ res.x_weights, (y - y.mean(0)) @ res.y_weights
    corr = [np.corrcoef(cx[:, k], cy[:, k])[0, 1] for k in range(3)]
    np.testing.assert_allclose(corr, rho, atol=1e-10)


def test_regularisation_shrinks_inflated_correlations(rng):
    x, y = rng.normal(size=(6, 5)), rng.normal(size=(6, 5))  # independent, but p, q = N - 1
    raw = canonical_correlations(x, y).correlations
    np.testing.assert_allclose(raw, 1.0, atol=1e-8)  # the inflation: every correlation is 1
    reg = canonical_correlations(x, y, reg=0.5).correlations
    assert reg.mean() < 0.9
    assert np.all((canonical_correlations(x, y, reg=1.0).correlations <= 1))


def test_structure_matrix_diagonal_and_symmetry(rng):
    n = 30
    base = rng.normal(size=(n, 4, 3))
    shapes = np.concatenate([base, base + 0.01 * rng.normal(size=base.shape), rng.normal(size=(n, 4, 3))], 1)
    sl = {"A": slice(0, 4), "B": slice(4, 8), "C": slice(8, 12)}
    w = structure_correlations(shapes, sl, variance=0.95)
    np.testing.assert_allclose(np.diag(w), 1.0)
    np.testing.assert_allclose(w, w.T)
    assert w[0, 1] > 0.9 and w[0, 2] < w[0, 1]


def test_singular_covariance_error(rng):
    x = rng.normal(size=(20, 2))
    x = np.c_[x, x[:, 0] + x[:, 1]]
    with pytest.raises(KneeFMError, match="singular"):
        canonical_correlations(x, rng.normal(size=(20, 2)))
    assert canonical_correlations(x, rng.normal(size=(20, 2)), reg=0.1).correlations.shape == (2,)
