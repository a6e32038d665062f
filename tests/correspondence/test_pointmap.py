import numpy as np
import pytest

from kneefm.correspondence.fmap_solvers import descriptor_coefficients, procrustes_fmap
from kneefm.correspondence.pointmap import fmap_from_pointmap, nearest_neighbours, pointmap_from_fmap
from kneefm.errors import KneeFMError
from kneefm.geometry.shape import Shape


def exact_pushforward(T, S, s2t, k):
    """C_{T->S} = Phi_S^+ Pi_{s2t} Phi_T with Pi_{s2t}[j, s2t[j]] = 1 (n_S, n_T)."""
    return S.evecs[:, :k].T @ (S.vertex_areas[:, None] * T.evecs[s2t, :k])


@pytest.mark.parametrize("n,d", [(300, 3), (300, 35)])
def test_nearest_neighbours_matches_brute_force(n, d):
    r = np.random.default_rng(d)
    P, Q = r.normal(size=(n, d)), r.normal(size=(200, d))
    ref = np.argmin(((Q[:, None, :] - P[None, :, :]) ** 2).sum(-1), axis=1)
    assert np.array_equal(nearest_neighbours(P, Q), ref)


def test_pointmap_recovers_permutation_from_exact_fmap(permuted_pair):
    T, S, perm = permuted_pair                      # true t2s = perm
    s2t = np.argsort(perm)
    k = 30
    C = exact_pushforward(T, S, s2t, k)             # (k_S, k_T), T -> S
    assert np.allclose(C @ C.T, np.eye(k), atol=1e-6)
    assert np.array_equal(pointmap_from_fmap(C, T, S), perm)
    # identity map of a shape onto itself
    assert np.array_equal(pointmap_from_fmap(np.eye(k), T, T), np.arange(T.n_verts))
    # the orthogonal alternative Phi_T C^T vs Phi_S gives the same map for orthogonal C
    alt = nearest_neighbours(S.evecs[:, :k], T.evecs[:, :k] @ C.T)
    assert np.array_equal(alt, perm)


def test_fmap_from_pointmap_matches_loop_and_roundtrips(permuted_pair):
    T, S, perm = permuted_pair
    k = 20
    C = fmap_from_pointmap(perm, T, S, k)
    ref = np.zeros((k, k))
    for i in range(T.n_verts):                     # C_ab = sum_i m_i phi^S_a(t2s_i) phi^T_b(i)
        ref += T.vertex_areas[i] * np.outer(S.evecs[perm[i], :k], T.evecs[i, :k])
    assert np.allclose(C, ref)
    # area-preserving bijection: equals the push-forward Phi_S^+ Pi_{s2t} Phi_T
    assert np.allclose(C, exact_pushforward(T, S, np.argsort(perm), k), atol=1e-8)
    assert np.array_equal(pointmap_from_fmap(C, T, S), perm)
    assert fmap_from_pointmap(perm, T, S, (12, 15)).shape == (15, 12)


def test_eigenvector_sign_flips_absorbed_by_procrustes(permuted_pair):
    T, S, perm = permuted_pair
    flips = np.ones(S.k)
    flips[[1, 4, 7, 8]] = -1
    S_flip = Shape(S.verts, S.faces, S.normals, S.vertex_areas, S.evals, S.evecs * flips)
    k = 12
    x = T.verts
    F_T = np.c_[x, x ** 2, x[:, :1] * x[:, 1:], np.sin(x / 7.0), np.cos(x / 9.0), np.sin(x / 13.0)]
    F_S = np.empty_like(F_T)
    F_S[perm] = F_T                                  # descriptors travel with the vertices
    A = descriptor_coefficients(T, F_T, k)
    B = descriptor_coefficients(S_flip, F_S, k)
    C = procrustes_fmap(A, B)
    assert np.allclose(np.diag(C)[[1, 4, 7, 8]], -1, atol=1e-3)
    t2s = pointmap_from_fmap(C, T, S_flip)
    assert np.mean(t2s == perm) > 0.99


def test_pointmap_errors(permuted_pair):
    T, S, perm = permuted_pair
    with pytest.raises(KneeFMError, match="eigenpairs"):
        pointmap_from_fmap(np.eye(T.k + 1), T, S)
    with pytest.raises(KneeFMError, match="given together"):
        pointmap_from_fmap(np.eye(5), T, S, extra_src=np.zeros((T.n_verts, 2)))
    with pytest.raises(KneeFMError, match="point map"):
        fmap_from_pointmap(perm[:-1], T, S, 5)
    with pytest.raises(KneeFMError, match="indices"):
        fmap_from_pointmap(perm + S.n_verts, T, S, 5)


@pytest.mark.parametrize("block", [1, 7, 256, 5000])
def test_nearest_neighbours_independent_of_block(block):
    """Blocking only splits the query rows: the same argmins for any block size, and equal to the
    float64 brute force on well-separated random data."""
    r = np.random.default_rng(5)
    P, Q = r.normal(size=(700, 41)), r.normal(size=(300, 41))
    ref = np.argmin(((Q[:, None, :] - P[None, :, :]) ** 2).sum(-1), axis=1)
    assert np.array_equal(nearest_neighbours(P, Q, block=block), ref)
    assert np.array_equal(nearest_neighbours(P, Q, block=block), nearest_neighbours(P, Q, block=2048))


def test_subset_pointmap_equals_full_then_subset(permuted_pair):
    """Rows are selected before the product Phi_dst C; same map as forming all of Phi_dst C first."""
    from kneefm.correspondence.pointmap import spectral_embeddings, subset_embedding

    T, S, perm = permuted_pair
    r = np.random.default_rng(2)
    C = fmap_from_pointmap(perm, T, S, 15) + 0.1 * r.normal(size=(15, 15))
    e_T, e_S = 0.02 * T.verts, 0.02 * S.verts
    src, dst = np.sort(r.choice(T.n_verts, 200, replace=False)), np.sort(r.choice(S.n_verts, 400, replace=False))
    a, b = spectral_embeddings(C, T, S)
    a, b = np.concatenate([a, e_T], 1), np.concatenate([b, e_S], 1)
    np.testing.assert_allclose(subset_embedding(S.evecs, e_S, dst, 15, C), b[dst], rtol=0, atol=1e-14)
    ref = dst[np.argmin(((a[src][:, None] - b[dst][None]) ** 2).sum(-1), axis=1)]      # float64 brute force
    assert np.array_equal(pointmap_from_fmap(C, T, S, e_T, e_S, src, dst), ref)
    full = np.argmin(((a[:, None] - b[None]) ** 2).sum(-1), axis=1)
    assert np.array_equal(pointmap_from_fmap(C, T, S, e_T, e_S), full)


def test_weighted_source_basis_formula(permuted_pair):
    from kneefm.correspondence.pointmap import weighted_source_basis

    T = permuted_pair[0]
    assert np.array_equal(weighted_source_basis(T, 8), np.diag(T.vertex_areas) @ T.evecs[:, :8])
    sub, w = np.arange(0, T.n_verts, 5), np.linspace(1.0, 2.0, len(np.arange(0, T.n_verts, 5)))
    expected = (w * T.area / w.sum())[:, None] * T.evecs[sub, :8]
    np.testing.assert_allclose(weighted_source_basis(T, 8, sub, w), expected, rtol=1e-15, atol=0)
    assert np.array_equal(weighted_source_basis(T, 12, sub, w)[:, :8], weighted_source_basis(T, 8, sub, w))


def test_near_ties_in_float32_are_decided_in_float64_and_do_not_depend_on_the_order():
    """Queries a hair (1e-9, far below float32's resolution) nearer one of two points: the float64
    nearest is found, for the points in any order (a float32 product's rounding depends on a row's
    position in the matrix)."""
    rng = np.random.default_rng(3)
    base = rng.normal(size=(1500, 40))
    twins = base + 0.01 * rng.normal(size=base.shape)          # each point with a close twin
    P = np.concatenate([base, twins])
    a = rng.choice(len(base), size=200, replace=False)
    b = a + len(base)
    Q = 0.5 * (P[a] + P[b]) + 1e-9 * (P[a] - P[b])            # a hair nearer P[a] than its twin
    ref = np.argmin(((Q[:, None, :] - P[None, :, :]) ** 2).sum(-1), axis=1)
    assert np.array_equal(ref, a)
    assert np.array_equal(nearest_neighbours(P, Q), a)
    perm = rng.permutation(len(P))
    inverse = np.argsort(perm)
    assert np.array_equal(nearest_neighbours(P[perm], Q), inverse[a])
