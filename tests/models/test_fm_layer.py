import pytest
import torch

from kneefm.models.fm_layer import (FunctionalMapLayer, nearest_target_vertices, project_features, solve_fmap_lstsq,
                                    solve_fmap_procrustes)

G = torch.Generator().manual_seed(0)


def test_project_features_matches_loop():
    evecs = torch.randn(2, 7, 3, generator=G, dtype=torch.float64)
    mass = torch.rand(2, 7, generator=G, dtype=torch.float64)
    F = torch.randn(2, 7, 4, generator=G, dtype=torch.float64)
    A = project_features(evecs, mass, F)
    for b in range(2):
        for i in range(3):
            for c in range(4):
                ref = sum(evecs[b, v, i] * mass[b, v] * F[b, v, c] for v in range(7))
                assert A[b, i, c].item() == pytest.approx(ref.item(), rel=1e-12)


@pytest.mark.parametrize("ridge", [0.0, 1e-12])
def test_lstsq_recovers_known_map(ridge):
    B, k_src, k_dst, d = 3, 6, 5, 40
    A = torch.randn(B, k_src, d, generator=G, dtype=torch.float64)
    C_true = torch.randn(B, k_dst, k_src, generator=G, dtype=torch.float64)
    C = solve_fmap_lstsq(A, C_true @ A, ridge=ridge)
    assert C.shape == (B, k_dst, k_src)
    assert torch.allclose(C, C_true, atol=1e-5)


def test_lstsq_is_least_squares_with_noise():
    # The residual must be orthogonal to the rows of A (normal equations).
    A = torch.randn(2, 5, 30, generator=G, dtype=torch.float64)
    Bc = torch.randn(2, 4, 30, generator=G, dtype=torch.float64)
    C = solve_fmap_lstsq(A, Bc)
    assert torch.allclose((C @ A - Bc) @ A.transpose(1, 2), torch.zeros(2, 4, 5, dtype=torch.float64), atol=1e-10)


def test_lstsq_gradcheck():
    A = torch.randn(1, 3, 8, generator=G, dtype=torch.float64, requires_grad=True)
    Bc = torch.randn(1, 3, 8, generator=G, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: solve_fmap_lstsq(a, b), (A, Bc))
    assert torch.autograd.gradcheck(lambda a, b: solve_fmap_lstsq(a, b, ridge=1e-3), (A, Bc))


def test_procrustes_recovers_orthogonal_map_with_reflection():
    B, k, d = 2, 8, 30
    Q, _ = torch.linalg.qr(torch.randn(B, k, k, generator=G, dtype=torch.float64))
    Q[0, :, 0] *= -1                       # one proper, one improper: both must be recovered
    A = torch.randn(B, k, d, generator=G, dtype=torch.float64)
    C = solve_fmap_procrustes(A, Q @ A)
    assert torch.allclose(C, Q, atol=1e-10)
    assert torch.allclose(C.transpose(1, 2) @ C, torch.eye(k, dtype=torch.float64).expand(B, k, k), atol=1e-10)


def test_procrustes_beats_any_orthogonal_on_noisy_data():
    A = torch.randn(1, 4, 20, generator=G, dtype=torch.float64)
    Bc = torch.randn(1, 4, 20, generator=G, dtype=torch.float64)
    best = (solve_fmap_procrustes(A, Bc) @ A - Bc).norm()
    for _ in range(50):
        Q, _ = torch.linalg.qr(torch.randn(1, 4, 4, generator=G, dtype=torch.float64))
        assert (Q @ A - Bc).norm() >= best - 1e-12


def test_layer_and_validation():
    A = torch.randn(2, 4, 10, generator=G)
    layer = FunctionalMapLayer("procrustes")
    assert layer(A, A).shape == (2, 4, 4)
    with pytest.raises(ValueError, match="solver"):
        FunctionalMapLayer("svd")
    with pytest.raises(ValueError, match="same batch"):
        solve_fmap_lstsq(A, torch.randn(3, 4, 10))
    with pytest.raises(ValueError, match="descriptor channels"):
        solve_fmap_lstsq(torch.randn(1, 5, 3), torch.randn(1, 5, 3))


def test_nearest_target_vertices_identity_map_and_padding():
    evecs = torch.randn(1, 30, 5, generator=G)
    perm = torch.randperm(30, generator=G)
    valid = torch.ones(1, 30, dtype=torch.bool)
    pred = nearest_target_vertices(torch.eye(5)[None], evecs[:, perm], evecs, valid, chunk=7)
    assert torch.equal(pred[0], perm)
    valid[0, perm[0]] = False
    pred = nearest_target_vertices(torch.eye(5)[None], evecs[:, perm], evecs, valid)
    assert pred[0, 0] != perm[0]
