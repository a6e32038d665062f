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
