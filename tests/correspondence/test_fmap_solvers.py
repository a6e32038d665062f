import numpy as np
import pytest
from scipy.stats import ortho_group

from kneefm.correspondence.fmap_solvers import (FmapEnergy, descriptor_coefficients, least_squares_fmap,
                                                nearest_orthogonal, procrustes_fmap, standardise_descriptors,
                                                stiefel_fmap, stiefel_project_tangent)
from kneefm.errors import KneeFMError

rng = np.random.default_rng(0)


def test_procrustes_recovers_orthogonal_map_exactly():
    k, q = 12, 30
    C = ortho_group.rvs(k, random_state=1)
    C[:, 0] *= -1                                   # a sign flip of one source eigenvector
    A = rng.normal(size=(k, q))
    assert np.allclose(procrustes_fmap(A, C @ A), C, atol=1e-10)


def test_procrustes_refuses_underdetermined():
    with pytest.raises(KneeFMError, match="underdetermined"):
        procrustes_fmap(rng.normal(size=(10, 4)), rng.normal(size=(10, 4)))
    with pytest.raises(KneeFMError, match="same q"):
        procrustes_fmap(rng.normal(size=(10, 20)), rng.normal(size=(10, 21)))


def test_least_squares_exact_and_against_kronecker_reference():
    k_src, k_dst, q = 5, 6, 20
    C = rng.normal(size=(k_dst, k_src))
    A = rng.normal(size=(k_src, q))
    assert np.allclose(least_squares_fmap(A, C @ A), C)
    B = rng.normal(size=(k_dst, q))
    ls, ld = np.sort(rng.uniform(0, 3, k_src)), np.sort(rng.uniform(0, 3, k_dst))
    mu = 0.7
    got = least_squares_fmap(A, B, ls, ld, commutativity=mu)
    # brute force: minimise ||(A^T kron I) vec(C) - vec(B)||^2 + mu ||(Ls kron I - I kron Ld) vec(C)||^2
    ref = max(ls.max(), ld.max())
    Ls, Ld = np.diag(ls / ref), np.diag(ld / ref)
    M_data = np.kron(A.T, np.eye(k_dst))            # vec(C A) = (A^T kron I) vec(C), column-major vec
    M_comm = np.kron(Ls, np.eye(k_dst)) - np.kron(np.eye(k_src), Ld)
    lhs = M_data.T @ M_data + mu * M_comm.T @ M_comm
    vecC = np.linalg.solve(lhs, M_data.T @ B.flatten(order="F"))
    assert np.allclose(got, vecC.reshape((k_dst, k_src), order="F"), atol=1e-10)


@pytest.mark.parametrize("shape", [(7, 7), (9, 6)])
def test_energy_gradient_matches_finite_differences(shape):
    k_dst, k_src = shape
    A, B = rng.normal(size=(k_src, 15)), rng.normal(size=(k_dst, 15))
    E = FmapEnergy(A, B, np.sort(rng.uniform(0, 2, k_src)), np.sort(rng.uniform(0, 2, k_dst)), alpha=0.3, beta=0.8)
    C = rng.normal(size=(k_dst, k_src))
    G = E.gradient(C)
    h = 1e-6
    num = np.zeros_like(C)
    for idx in np.ndindex(C.shape):
        d = np.zeros_like(C)
        d[idx] = h
        num[idx] = (E.value(C + d) - E.value(C - d)) / (2 * h)
    assert np.allclose(G, num, rtol=1e-6, atol=1e-6)
    # the value is the literal energy
    ls, ld = E.ls, E.ld
    lit = (np.sum((C @ A - B) ** 2) + 0.3 * np.trace(C.T @ np.diag(ld) @ C)
           + 0.8 * np.sum((C @ np.diag(ls) - np.diag(ld) @ C) ** 2))
    assert np.isclose(E.value(C), lit)


def _problem(k_src=6, k_dst=6, q=20, noise=0.3, seed=2):
    r = np.random.default_rng(seed)
    C = ortho_group.rvs(k_dst, random_state=seed)[:, :k_src]
    A = r.normal(size=(k_src, q))
    B = C @ A + noise * r.normal(size=(k_dst, q))
    return A, B, np.linspace(0, 1, k_src) ** 2 + 0.01, np.linspace(0, 1.2, k_dst) ** 2


def test_stiefel_alpha_beta_zero_is_procrustes():
    A, B, ls, ld = _problem()
    assert np.allclose(stiefel_fmap(A, B, ls, ld, 0.0, 0.0), procrustes_fmap(A, B), atol=1e-10)


def test_dirichlet_term_is_inert_on_square_orthogonal_group():
    # tr(C^T L C) = tr(L) for square orthogonal C: Eq. (6) on S(k, k) has the Procrustes minimiser
    A, B, ls, ld = _problem()
    C, info = stiefel_fmap(A, B, ls, ld, alpha=5.0, beta=0.0, return_info=True)
    assert np.allclose(C, procrustes_fmap(A, B), atol=1e-8)
    Q = ortho_group.rvs(6, random_state=5)
    assert np.isclose(np.trace(Q.T @ np.diag(ld) @ Q), ld.sum())


@pytest.mark.parametrize("k_dst,alpha,beta", [(6, 0.0, 2.0), (8, 3.0, 0.0), (8, 1.0, 1.0)])
def test_stiefel_first_order_conditions_and_local_optimality(k_dst, alpha, beta):
    A, B, ls, ld = _problem(k_src=6, k_dst=k_dst)
    C, info = stiefel_fmap(A, B, ls, ld, alpha, beta, max_iter=5000, grad_tol=1e-9, f_tol=0.0,
                           return_info=True)
    E = FmapEnergy(A, B, ls, ld, alpha, beta)
    assert np.allclose(C.T @ C, np.eye(6), atol=1e-10)
    rgrad = stiefel_project_tangent(C, E.gradient(C))
    assert np.linalg.norm(rgrad) < 1e-6 * max(1.0, np.linalg.norm(E.gradient(C)))
    # no feasible nearby point is better, and the Procrustes start is not better
    r = np.random.default_rng(0)
    for _ in range(50):
        C2 = nearest_orthogonal(C + 1e-2 * r.normal(size=C.shape))
        assert E.value(C2) >= E.value(C) - 1e-10
    assert E.value(C) <= E.value(nearest_orthogonal(B @ A.T)) + 1e-12


def test_stiefel_rejects_wide_maps():
    A, B, ls, ld = _problem(k_src=6, k_dst=6)
    with pytest.raises(KneeFMError, match="k_dst >= k_src"):
        stiefel_fmap(np.vstack([A, A[:1]]), B, np.r_[ls, 1.0], ld)


def test_descriptor_coefficients_and_standardise(bumpy):
    shape = bumpy[0]
    F = np.c_[shape.verts, np.ones(shape.n_verts)]
    Aco = descriptor_coefficients(shape, F, 10)
    assert Aco.shape == (10, 4)
    assert np.allclose(Aco, shape.evecs[:, :10].T @ np.diag(shape.vertex_areas) @ F)
    Fs = standardise_descriptors(F, shape.vertex_areas)
    w = shape.vertex_areas / shape.area
    assert np.allclose(w @ Fs, 0, atol=1e-12)
    assert np.allclose(w @ Fs[:, :3] ** 2, 1) and np.allclose(Fs[:, 3], 0)
    with pytest.raises(KneeFMError, match="rows"):
        descriptor_coefficients(shape, F[:-1], 10)
    F_nan = F.copy()
    F_nan[3, 1] = np.nan
    with pytest.raises(KneeFMError, match="NaN"):
        descriptor_coefficients(shape, F_nan, 10)


def test_standardise_descriptors_equals_the_previous_formula():
    """The in-place version is the former expression bit for bit (constant channels, negative
    peaks, a channel constant up to round-off)."""
    r = np.random.default_rng(4)
    n = 500
    mass = r.uniform(0.5, 1.5, n)
    F = np.c_[r.normal(size=(n, 5)), -3.0 - np.abs(r.normal(size=n)), np.full(n, 7.0),
              7.0 + 1e-15 * r.normal(size=n), np.zeros(n)]
    w = mass / mass.sum()
    Fc = F - w @ F
    rms = np.sqrt(w @ Fc ** 2)
    constant = rms <= 1e-12 * np.maximum(np.max(np.abs(F), axis=0), 1e-300)
    previous = np.where(constant[None, :], 0.0, Fc / np.where(constant, 1.0, rms)[None, :])
    out = standardise_descriptors(F, mass)
    assert constant.tolist() == [False] * 6 + [True, True, True]
    assert np.array_equal(out, previous) and np.array_equal(np.signbit(out), np.signbit(previous))
