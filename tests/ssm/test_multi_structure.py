import numpy as np
import pytest

from kneefm.errors import KneeFMError
from kneefm.ssm.multi_structure import build_models, weighted_model
from kneefm.ssm.pca import pca

SL = {"FB": slice(0, 6), "FC": slice(6, 10), "TB": slice(10, 15)}


def _correlated(rng, n=50):
    """Three structures driven by shared latent factors (so they co-vary)."""
    z = rng.normal(size=(n, 3)) * [5.0, 2.0, 1.0]
    maps = rng.normal(size=(3, 15 * 3))
    return (rng.normal(size=45) * 20 + z @ maps + 0.05 * rng.normal(size=(n, 45))).reshape(n, 15, 3)


def test_pdm_equals_plain_pca(rng):
    x = _correlated(rng)
    m = build_models(x, SL, "pdm")["all"]
    ref = pca(x.reshape(len(x), -1))
    np.testing.assert_allclose(m.eigenvalues, ref.eigenvalues, rtol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(m.modes * ref.modes, 0)), 1.0, atol=1e-8)


def test_weighted_matches_brute_force_gsvd(rng):
    x = _correlated(rng).reshape(50, -1)
    w = {"FB": 0.7, "FC": 1.0, "TB": 0.2}
    m = weighted_model(x, SL, w, n_modes=3)
    omega = np.concatenate([np.full(3 * (s.stop - s.start), w[k]) for k, s in SL.items()])
    lt = (x - x.mean(0)) @ np.diag(np.sqrt(omega))                     # Eq. 7 with W = I
    _, s, vt = np.linalg.svd(lt, full_matrices=False)
    v_l = np.diag(omega ** -0.5) @ vt[:3].T                             # Eq. 9
    sign = np.sign(np.sum(m.modes * v_l * omega[:, None], 0))
    np.testing.assert_allclose(m.modes, v_l * sign, atol=1e-9)
    np.testing.assert_allclose(m.eigenvalues, s[:3] ** 2 / 49, rtol=1e-9)
    np.testing.assert_allclose(m.modes.T @ np.diag(omega) @ m.modes, np.eye(3), atol=1e-9)
    # Eq. 11 (read with the orthonormal basis): b = V~^T Omega^{1/2} (Y - mean) = P^T Omega (Y - mean)
    b = m.project(x.reshape(50, 15, 3))
    np.testing.assert_allclose(b, lt @ vt[:3].T * sign, atol=1e-8)


def test_independent_model_is_structure_pca_plus_regression(rng):
    x = _correlated(rng)
    models = build_models(x, SL, "independent", n_modes=2)
    assert set(models) == set(SL)
    fc = models["FC"]
    own = pca(x[:, SL["FC"]].reshape(50, -1), n_modes=2)
    rows = fc.coordinate_index("FC")
    np.testing.assert_allclose(fc.eigenvalues, own.eigenvalues, rtol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(fc.modes[rows] * own.modes, 0)), 1.0, atol=1e-8)
    # zero-weight rows: least-squares regression of the other structures on FC's scores
    other = fc.coordinate_index(["FB", "TB"])
    lc = x.reshape(50, -1) - x.reshape(50, -1).mean(0)
    scores = lc[:, rows] @ fc.modes[rows]
    coef = np.linalg.lstsq(scores, lc[:, other], rcond=None)[0]
    np.testing.assert_allclose(fc.modes[other], coef.T, atol=1e-9)
    # and it is the w -> 0 limit of the weighted model
    near = weighted_model(x, SL, {"FB": 1e-9, "FC": 1.0, "TB": 1e-9}, n_modes=2)
    np.testing.assert_allclose(np.abs(near.modes), np.abs(fc.modes), atol=1e-5)


def test_somos_uses_cca_weights(rng):
    x = _correlated(rng)
    models = build_models(x, SL, "somos", cca_reg=0.1)
    for name, m in models.items():
        w = m.omega[m.coordinate_index(name)]
        assert np.all(w == 1.0)
        assert np.all((m.omega >= 0) & (m.omega <= 1))
    with pytest.raises(KneeFMError, match="scheme"):
        build_models(x, SL, "bogus")
    with pytest.raises(KneeFMError, match="method"):
        build_models(x, SL, "pdm", method="ica")
