import pytest
import torch

from kneefm.models.losses import hard_geodesic_error, soft_correspondence, soft_error_loss


def brute_force_loss(C, phi_x, phi_y, geo, normalization):
    """Double loop over source samples x and target anchors y, straight from the definition."""
    B, a, s = geo.shape
    total = 0.0
    for b in range(B):
        for x in range(s):
            col = [abs(sum(phi_y[b, y, i] * C[b, i, j] * phi_x[b, x, j]
                           for i in range(C.shape[1]) for j in range(C.shape[2]))) for y in range(a)]
            norm = sum(col) if normalization == "l1" else sum(c * c for c in col) ** 0.5
            for y in range(a):
                w = col[y] / norm
                total += w * geo[b, y, x] if normalization == "l1" else (w * geo[b, y, x]) ** 2
    return total / (B * s)


def _random_problem(seed=0, B=2, a=5, s=4, kx=3, ky=4):
    g = torch.Generator().manual_seed(seed)
    C = torch.randn(B, ky, kx, generator=g, dtype=torch.float64)
    phi_x = torch.randn(B, s, kx, generator=g, dtype=torch.float64)
    phi_y = torch.randn(B, a, ky, generator=g, dtype=torch.float64)
    geo = torch.rand(B, a, s, generator=g, dtype=torch.float64) * 10
    return C, phi_x, phi_y, geo


@pytest.mark.parametrize("normalization", ["l1", "l2"])
def test_loss_matches_brute_force(normalization):
    C, phi_x, phi_y, geo = _random_problem()
    P = soft_correspondence(C, phi_x, phi_y, normalization=normalization)
    loss = soft_error_loss(P, geo, normalization=normalization)
    ref = brute_force_loss(C.numpy(), phi_x.numpy(), phi_y.numpy(), geo.numpy(), normalization)
    assert loss.item() == pytest.approx(ref, rel=1e-10)


@pytest.mark.parametrize("normalization", ["l1", "l2"])
def test_columns_are_distributions(normalization):
    C, phi_x, phi_y, _ = _random_problem(1)
    P = soft_correspondence(C, phi_x, phi_y, normalization=normalization)
    mass = P.sum(1) if normalization == "l1" else P.square().sum(1)
    assert torch.allclose(mass, torch.ones_like(mass))
    assert (P >= 0).all()


@pytest.mark.parametrize("normalization", ["l1", "l2"])
def test_loss_gradcheck(normalization):
    C, phi_x, phi_y, geo = _random_problem(2)
    C.requires_grad_(True)
    phi_x.requires_grad_(True)

    def f(C, phi_x):
        return soft_error_loss(soft_correspondence(C, phi_x, phi_y, normalization), geo, normalization)

    assert torch.autograd.gradcheck(f, (C, phi_x))


@pytest.mark.parametrize("normalization", ["l1", "l2"])
def test_loss_zero_for_exact_permutation(normalization):
    # Target rows = anchors; every source sample x sits exactly on anchor perm[x].
    n = 6
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(0))
    pts = torch.rand(n, 3, dtype=torch.float64)
    d = torch.cdist(pts, pts)                                       # d(y, y') on the target
    geo = d[:, perm][None]                                          # (1, a, s): d(anchor y, y*(x))
    # Orthonormal spectral rows: phi_y = I, source x has phi_x = e_{perm[x]}, C = I.
    phi_y = torch.eye(n, dtype=torch.float64)[None]
    phi_x = torch.eye(n, dtype=torch.float64)[perm][None]
    P = soft_correspondence(torch.eye(n, dtype=torch.float64)[None], phi_x, phi_y, normalization)
    assert torch.equal(P[0].argmax(0), perm)
    assert soft_error_loss(P, geo, normalization).item() == pytest.approx(0.0, abs=1e-12)
    assert hard_geodesic_error(P, geo).item() == pytest.approx(0.0, abs=1e-12)
    # A wrong permutation has a positive loss.
    P_wrong = soft_correspondence(torch.eye(n, dtype=torch.float64)[None], phi_x.roll(1, dims=1), phi_y,
                                  normalization)
    assert soft_error_loss(P_wrong, geo, normalization).item() > 0.01


def test_bad_inputs():
    C, phi_x, phi_y, geo = _random_problem()
    with pytest.raises(ValueError, match="basis sizes"):
        soft_correspondence(C, phi_y, phi_y)
    with pytest.raises(ValueError, match="normalization"):
        soft_correspondence(C, phi_x, phi_y, normalization="softmax")
    with pytest.raises(ValueError, match="same shape"):
        soft_error_loss(torch.zeros(1, 2, 3), torch.zeros(1, 3, 2))
