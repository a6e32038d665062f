"""Per-vertex feature extractors for FMNet: a residual MLP (Litany et al. 2017) and mesh GNNs.

Every extractor maps descriptors ``x (N, d_in)`` of the vertices of one or several shapes
(concatenated, PyG style) to refined descriptors ``(N, out_dim)``. The mesh extractors also take
``edge_index (2, E)``: directed mesh edges (both directions), offset per shape when shapes are
concatenated. All extractors are equivariant to a permutation of the vertices (the MLP acts on
each vertex alone; message passing sums / maxes over neighbour sets). BatchNorm normalises
over the vertex axis, so in training mode the statistics are those of all vertices passed in.

Choose one by name with :func:`build_extractor` (``"resmlp"``, ``"edgeconv"``, ``"gcn"``).
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import nn

from kneefm.errors import KneeFMError


class ResidualBlock(nn.Module):
    """``y = ReLU(BN(W2 ReLU(BN(W1 x))) + S x)``, with ``S`` = identity, or a linear projection
    when the width changes (He et al. 2016; the FMNet block of Litany et al. 2017).

    Shapes:
        x (N, in_dim) -> (N, out_dim)
    """

    def __init__(self, in_dim: int, out_dim: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.Linear(in_dim, out_dim), nn.BatchNorm1d(out_dim), nn.ReLU(inplace=True),
            nn.Linear(out_dim, out_dim), nn.BatchNorm1d(out_dim),
        )
        self.skip = nn.Identity() if in_dim == out_dim else nn.Linear(in_dim, out_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.body(x) + self.skip(x))

    def folded_forward(self, x: torch.Tensor) -> torch.Tensor:
        """The eval-mode :meth:`forward` with each BatchNorm folded into the Linear before it
        (:func:`fold_linear_bn`): the same map up to float rounding, two matrix products and no
        normalisation passes. Only for eval mode (running statistics); training is unchanged.

        Shapes:
            x (N, in_dim) -> (N, out_dim)
        """
        W1, b1 = fold_linear_bn(self.body[0], self.body[1])
        W2, b2 = fold_linear_bn(self.body[3], self.body[4])
        h = torch.relu(torch.nn.functional.linear(x, W1, b1))
        return torch.relu(torch.nn.functional.linear(h, W2, b2) + self.skip(x))


def fold_linear_bn(linear: nn.Linear, bn: nn.BatchNorm1d) -> tuple[torch.Tensor, torch.Tensor]:
    """Weights of ``x -> BN_eval(linear(x))`` as one affine map ``x Wᵀ + b``.

    ``BN_eval(y) = γ (y − μ) / sqrt(σ² + ε) + β`` with the running ``μ``, ``σ²``; with ``s = γ / sqrt(σ² + ε)``:
    ``W = diag(s) W_lin``, ``b = s (b_lin − μ) + β``.

    Shapes:
        linear: in -> out, bn: out -> W (out, in), b (out,).
    """
    if bn.running_mean is None or bn.running_var is None:
        raise KneeFMError("BatchNorm without running statistics cannot be folded (track_running_stats=False)")
    scale = torch.rsqrt(bn.running_var + bn.eps)
    if bn.weight is not None:
        scale = bn.weight * scale
    bias = linear.bias if linear.bias is not None else torch.zeros_like(bn.running_mean)
    shift = (bias - bn.running_mean) * scale
    if bn.bias is not None:
        shift = shift + bn.bias
    return linear.weight * scale[:, None], shift


class ResidualMLP(nn.Module):
    """FMNet feature refiner: ``n_blocks`` residual blocks of width ``width`` applied per vertex.

    Defaults are the paper's (SHOT-352 in, 7 blocks of width 352). The first block projects the
    skip connection when ``in_dim != width``. The mesh is not used (``edge_index`` is ignored).

    Shapes:
        x (N, in_dim) -> (N, width)
    """

    needs_edges = False

    def __init__(self, in_dim: int = 352, width: int = 352, n_blocks: int = 7):
        super().__init__()
        if n_blocks < 1:
            raise KneeFMError(f"ResidualMLP needs n_blocks >= 1, got {n_blocks}")
        dims = [in_dim] + [width] * n_blocks
        self.blocks = nn.Sequential(*[ResidualBlock(a, b) for a, b in zip(dims[:-1], dims[1:])])
        self.out_dim = width

    def forward(self, x: torch.Tensor, edge_index: torch.Tensor | None = None) -> torch.Tensor:
        _check_features(x)
        return self.blocks(x)

    def inference(self, x: torch.Tensor, edge_index: torch.Tensor | None = None) -> torch.Tensor:
        """Eval-mode :meth:`forward` with BatchNorm folded into the Linear layers
        (:meth:`ResidualBlock.folded_forward`; equal up to float rounding, tests compare), run without
        autograd. In training mode it is :meth:`forward` (batch statistics cannot be folded).

        Shapes:
            x (N, in_dim) -> (N, width)
        """
        _check_features(x)
        with torch.inference_mode():
            if self.training:
                return self.blocks(x)
            for block in self.blocks:
                x = block.folded_forward(x)
            return x


class _MeshGNN(nn.Module):
    """Shared skeleton of the mesh GNNs: input linear lift, ``n_layers`` residual graph
    convolutions ``h <- ReLU(BN(conv(h, E)) + h)``, and a per-vertex residual block head.

    Shapes:
        x (N, in_dim), edge_index (2, E) int64 -> (N, width)
    """

    needs_edges = True

    def __init__(self, in_dim: int, width: int, n_layers: int, make_conv: Callable[[int], nn.Module]):
        super().__init__()
        if n_layers < 1:
            raise KneeFMError(f"{type(self).__name__} needs n_layers >= 1, got {n_layers}")
        self.lift = nn.Linear(in_dim, width)
        self.convs = nn.ModuleList([make_conv(width) for _ in range(n_layers)])
        self.norms = nn.ModuleList([nn.BatchNorm1d(width) for _ in range(n_layers)])
        self.head = ResidualBlock(width, width)
        self.out_dim = width

    def forward(self, x: torch.Tensor, edge_index: torch.Tensor | None = None) -> torch.Tensor:
        _check_features(x)
        if edge_index is None:
            raise KneeFMError(f"{type(self).__name__} runs over mesh edges: pass edge_index (2, E)")
        if edge_index.dim() != 2 or edge_index.shape[0] != 2:
            raise KneeFMError(f"edge_index must be (2, E), got {tuple(edge_index.shape)}")
        h = self.lift(x)
        for conv, norm in zip(self.convs, self.norms):
            h = torch.relu(norm(conv(h, edge_index)) + h)
        return self.head(h)


class MeshEdgeConv(_MeshGNN):
    """EdgeConv (Wang et al. 2019) over the fixed mesh graph:
    ``h_i' = max_{j in N(i)} MLP([h_i, h_j - h_i])``, so each vertex sees its 1-ring descriptors;
    ``n_layers`` layers reach the ``n_layers``-ring. Uses the given mesh edges (no k-NN graph).

    Shapes:
        x (N, in_dim), edge_index (2, E) -> (N, width)
    """

    def __init__(self, in_dim: int = 352, width: int = 128, n_layers: int = 3):
        from torch_geometric.nn import EdgeConv

        def make(w: int) -> nn.Module:
            return EdgeConv(nn.Sequential(nn.Linear(2 * w, w), nn.ReLU(inplace=True), nn.Linear(w, w)),
                            aggr="max")

        super().__init__(in_dim, width, n_layers, make)


class MeshGCN(_MeshGNN):
    """Graph convolutions (Kipf & Welling 2017) over the mesh graph:
    ``H' = D^-1/2 (A + I) D^-1/2 H W`` with ``A`` the vertex adjacency.

    Shapes:
        x (N, in_dim), edge_index (2, E) -> (N, width)
    """

    def __init__(self, in_dim: int = 352, width: int = 128, n_layers: int = 3):
        from torch_geometric.nn import GCNConv

        super().__init__(in_dim, width, n_layers, lambda w: GCNConv(w, w))


EXTRACTORS: dict[str, type[nn.Module]] = {
    "resmlp": ResidualMLP,
    "edgeconv": MeshEdgeConv,
    "gcn": MeshGCN,
}


def build_extractor(name: str, **kwargs) -> nn.Module:
    """Instantiate the extractor registered under ``name`` with keyword arguments ``kwargs``."""
    try:
        cls = EXTRACTORS[name]
    except KeyError:
        raise KneeFMError(f"unknown feature extractor {name!r}; choose one of {sorted(EXTRACTORS)}") from None
    return cls(**kwargs)


def _check_features(x: torch.Tensor) -> None:
    if x.dim() != 2:
        raise KneeFMError(f"per-vertex features must be (N, d), got shape {tuple(x.shape)}")
