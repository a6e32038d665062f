"""Conversions between point maps and functional maps.

Direction (project contract): ``t2s[i]`` is the destination (subject) vertex matched to source
(template) vertex ``i``; ``C = C_{src->dst}`` has shape ``(k_dst, k_src)`` and maps source
spectral coefficients to destination ones.

Derivation. A functional map fitted to descriptors, ``B ≈ C A`` with ``F_dst ≈ Π_{d→s} F_src``
(each destination vertex carries the descriptor of its source match), is the *push-forward*

    C = Phi_dst⁺ Π_{d→s} Phi_src,   Phi_dst⁺ = Phi_dstᵀ M_dst,   Π_{d→s} (n_dst, n_src) 0/1,

so ``Phi_dst C ≈ Π_{d→s} Phi_src``: row ``j`` of ``Phi_dst C`` is the source embedding
``Phi_src[s(j)]`` of the source vertex matched to ``j``. Hence the source vertex ``i`` lands on the
destination vertex whose row of ``Phi_dst C`` (n_dst, k_src) is nearest to ``Phi_src[i]``:

    t2s[i] = argmin_j || Phi_src[i] − (Phi_dst C)[j] ||.

This inverts the defining relation directly and needs no orthogonality. (The alternative
``argmin_j ||Phi_src[i] Cᵀ − Phi_dst[j]||`` replaces ``C⁻¹`` by ``Cᵀ``; both coincide when ``C`` is
square orthogonal, because right-multiplication by ``C`` preserves distances.)

Conversely, from ``t2s`` the functional map is ``C = Phi_dstᵀ Πᵀ M_src Phi_src`` with
``Π = Π_{s→d}`` (n_src, n_dst), ``Π[i, t2s[i]] = 1``: entry ``(a, b) = <φ^dst_a ∘ t2s, φ^src_b>_{L²(src)}``,
the adjoint of the exact pull-back ``Phi_src⁺ Π Phi_dst`` (``C_{dst->src}``). ``Πᵀ M_src`` pushes the
source vertex areas onto the destination, so for an area-preserving bijection it equals
``M_dst Π_{d→s}`` and the formula is the push-forward above; unlike ``Phi_dst⁺ Πᵀ Phi_src`` it stays
well defined when ``t2s`` is many-to-one (the usual case for different vertex counts).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from kneefm.correspondence.validation import check_pointmap, check_spectrum
from kneefm.errors import KneeFMError
from kneefm.geometry.shape import Shape


def nearest_neighbours(points: np.ndarray, queries: np.ndarray, block: int = 256) -> np.ndarray:
    """Index of the nearest row of ``points`` for each row of ``queries`` (exact).

    Low dimensions (d <= 6) use a cKDTree. Spectral embeddings (d ~ 35) defeat k-d trees (a query far
    from every point, as with a poor initial map, visits most of the tree), so there the squared
    distances ``||q||² − 2 q·p + ||p||²`` are evaluated in float32 blocks by matrix products
    (``argmin_j ||p_j||² − 2 q·p_j``; constant cost, ~35 ms CPU for 4K × 4K × 41 on one core). Rows
    are centred on the points' mean first to limit cancellation. ``block`` query rows at a time: a
    (256, 4K) float32 block (4 MB) stays in cache for the subtraction and the argmin, ~30 % less
    CPU than 2048-row blocks. A float32 product changes by an ulp with the block size and with a
    row's position in the matrix (BLAS tiling), so a relabelled copy of the points could tip a
    near-tie: every query whose second-best float32 value lies within the float32 error bound of
    its best (``4 d eps32 (|q|²/2 + max |p|²)``) has those candidates re-ranked by exact float64
    distances, ties going to the smallest coordinates. That made every matcher's map invariant to a
    relabelling of the subject (``tests/reliability/test_rigid_invariance.py``) at ~20 % of this
    function's time (a second min pass over each block).

    Shapes:
        points: (n, d), queries: (m, d) -> (m,) int64.
    """
    points = np.asarray(points, dtype=np.float64)
    queries = np.asarray(queries, dtype=np.float64)
    if points.ndim != 2 or queries.ndim != 2 or points.shape[1] != queries.shape[1] or len(points) == 0:
        raise KneeFMError(f"nearest neighbours need (n, d) points and (m, d) queries, got {points.shape} "
                          f"and {queries.shape}")
    if points.shape[1] <= 6:
        return cKDTree(points).query(queries, k=1, workers=-1)[1].astype(np.int64)
    centre = points.mean(axis=0)
    P64, Q64 = points - centre, queries - centre
    P, Q = P64.astype(np.float32), Q64.astype(np.float32)
    half_sq = 0.5 * np.einsum("ij,ij->i", P, P)
    # float32 values of ||p||²/2 − q·p are off by up to ~ n_dims · eps32 · (||q||² + max ||p||²)
    # (and by BLAS tiling, with a row's position): candidates within 4x that of the minimum are
    # re-ranked in float64, so that a relabelled or moved copy of the points gets the same matches
    slack = 4.0 * P.shape[1] * np.finfo(np.float32).eps * (
        0.5 * np.einsum("ij,ij->i", Q64, Q64) + float(np.max(np.einsum("ij,ij->i", P64, P64))))
    out = np.empty(len(Q), dtype=np.int64)
    PT = np.ascontiguousarray(P.T)
    for s in range(0, len(Q), block):
        G = Q[s:s + block] @ PT                              # (b, n) float32
        np.subtract(half_sq, G, out=G)                       # ||p||²/2 − q·p, in place
        best = G.argmin(axis=1)
        rows = np.arange(len(G))
        first = G[rows, best]
        G[rows, best] = np.inf
        limit = first + slack[s:s + block]
        for r in np.flatnonzero(G.min(axis=1) <= limit):     # near-ties: exact float64 distances
            G[r, best[r]] = first[r]
            cand = np.flatnonzero(G[r] <= limit[r])
            d = np.sum((P64[cand] - Q64[s + r]) ** 2, axis=1)
            best[r] = cand[np.lexsort((*P64[cand].T[::-1], d))[0]]     # ties: smallest coordinates
        out[s:s + block] = best
    return out


def spectral_embeddings(C: np.ndarray, shape_src: Shape, shape_dst: Shape) -> tuple[np.ndarray, np.ndarray]:
    """The two embeddings compared by :func:`pointmap_from_fmap`: ``Phi_src`` and ``Phi_dst C``.

    Shapes:
        C: (k_dst, k_src) src->dst -> (n_src, k_src), (n_dst, k_src).
    """
    C = check_fmap(C, shape_src, shape_dst)
    k_dst, k_src = C.shape
    return shape_src.evecs[:, :k_src], shape_dst.evecs[:, :k_dst] @ C


def check_fmap(C: np.ndarray, shape_src: Shape, shape_dst: Shape) -> np.ndarray:
    """``C`` as float64 after checking that it is 2-D and that both spectra carry its size.

    Shapes:
        C: (k_dst, k_src) -> (k_dst, k_src).
    """
    C = np.asarray(C, dtype=np.float64)
    if C.ndim != 2:
        raise KneeFMError(f"functional map must be 2-D (k_dst, k_src), got shape {C.shape}")
    check_spectrum(shape_src, C.shape[1], role="source")
    check_spectrum(shape_dst, C.shape[0], role="destination")
    return C


def _check_extra(extra: np.ndarray | None, n: int, name: str) -> np.ndarray | None:
    if extra is None:
        return None
    extra = np.asarray(extra, dtype=np.float64)
    if extra.ndim != 2 or extra.shape[0] != n:
        raise KneeFMError(f"{name} must be ({n}, p) extra per-vertex channels, got shape {extra.shape}")
    return extra


def pointmap_from_fmap(C: np.ndarray, shape_src: Shape, shape_dst: Shape,
                       extra_src: np.ndarray | None = None, extra_dst: np.ndarray | None = None,
                       src_vertices: np.ndarray | None = None, dst_vertices: np.ndarray | None = None
                       ) -> np.ndarray:
    """Point map src -> dst from a functional map ``C_{src->dst}``.

    ``t2s[i] = argmin_j ||[Phi_src[i], e_src[i]] − [(Phi_dst C)[j], e_dst[j]]||`` (module docstring).
    Optional ``extra_*`` channels (e.g. rigidly aligned, scaled coordinates / normals, see
    :mod:`kneefm.correspondence.orientation`) are appended to both embeddings; they break
    intrinsic symmetries that the spectral embedding cannot see. ``src_vertices`` restricts the
    queries, ``dst_vertices`` the candidates (sub-sampled refinement iterations).

    Shapes:
        C: (k_dst, k_src); extra_src: (n_src, p), extra_dst: (n_dst, p) -> t2s: (n_src,) int64
        indices into the destination vertices (or (len(src_vertices),) for a subset).
    """
    C = check_fmap(C, shape_src, shape_dst)
    if (extra_src is None) != (extra_dst is None):
        raise KneeFMError("extra_src and extra_dst must be given together")
    extra_src = _check_extra(extra_src, shape_src.n_verts, "extra_src")
    extra_dst = _check_extra(extra_dst, shape_dst.n_verts, "extra_dst")
    if extra_src is not None and extra_src.shape[1] != extra_dst.shape[1]:
        raise KneeFMError(f"extra_src has {extra_src.shape[1]} channels but extra_dst {extra_dst.shape[1]}")
    src = slice(None) if src_vertices is None else np.asarray(src_vertices, dtype=np.int64)
    dst = slice(None) if dst_vertices is None else np.asarray(dst_vertices, dtype=np.int64)
    queries = subset_embedding(shape_src.evecs, extra_src, src, C.shape[1])
    idx = nearest_neighbours(subset_embedding(shape_dst.evecs, extra_dst, dst, C.shape[0], C), queries)
    return idx if dst_vertices is None else dst[idx]


def subset_embedding(evecs: np.ndarray, extra: np.ndarray | None, rows, k: int,
                     C: np.ndarray | None = None) -> np.ndarray:
    """Rows ``rows`` of the point-map embedding ``[Phi[:, :k] (C), extra]``, restricted *before* the
    product (the rows of ``Phi C`` are those of ``Phi[rows] C``; only the selected rows are formed).

    Shapes:
        evecs: (n, >= k), extra: (n, p) or None, rows: index array or slice, C: (k, k') or None
        -> (len(rows), k' + p) (k' = k without ``C``).
    """
    emb = evecs[rows, :k]
    if C is not None:
        emb = emb @ C
    return emb if extra is None else np.concatenate([emb, extra[rows]], axis=1)


def _sizes(k) -> tuple[int, int]:
    return (int(k), int(k)) if np.isscalar(k) else (int(k[0]), int(k[1]))


def fmap_from_pointmap(t2s: np.ndarray, shape_src: Shape, shape_dst: Shape, k: int | tuple[int, int],
                       src_vertices: np.ndarray | None = None, src_weights: np.ndarray | None = None) -> np.ndarray:
    """Functional map ``C_{src->dst}`` induced by the point map ``t2s`` (src -> dst).

    ``C = Phi_dst[:, :k_dst]ᵀ Πᵀ M_src Phi_src[:, :k_src]`` with ``Π[i, t2s[i]] = 1`` (module docstring),
    i.e. ``C_ab = Σ_i m_i φ^dst_a(t2s_i) φ^src_b(i)``. With ``src_vertices`` (then ``t2s`` holds their
    matches only), the integral over the source is estimated from that subset with the weights
    ``m_i · area / Σ_subset m``, or with the given ``src_weights`` (len(src_vertices),) (e.g. the
    area of each sample's Voronoi cell, :func:`kneefm.correspondence.refine.sample_cell_areas`).

    Shapes:
        t2s: (n_src,) (or (len(src_vertices),)) indices into dst; k: int or (k_src, k_dst)
        -> C: (k_dst, k_src).
    """
    k_src, k_dst = _sizes(k)
    check_spectrum(shape_src, k_src, role="source")
    check_spectrum(shape_dst, k_dst, role="destination")
    n = shape_src.n_verts if src_vertices is None else len(src_vertices)
    t2s = check_pointmap(t2s, n, shape_dst.n_verts)
    return shape_dst.evecs[t2s, :k_dst].T @ weighted_source_basis(shape_src, k_src, src_vertices, src_weights)


def weighted_source_basis(shape_src: Shape, k_src: int, src_vertices: np.ndarray | None = None,
                          src_weights: np.ndarray | None = None) -> np.ndarray:
    """The quadrature side of :func:`fmap_from_pointmap`, ``M_src Phi_src[:, :k_src]`` (rows ``m_i φ(i)``),
    on all vertices or on ``src_vertices`` with the weights described there. Columns do not mix, so
    the first ``k`` columns of the result for ``k_src`` are the result for ``k``.

    Shapes:
        -> (n_src, k_src) or (len(src_vertices), k_src).
    """
    if src_vertices is None:
        return shape_src.vertex_areas[:, None] * shape_src.evecs[:, :k_src]
    src_vertices = np.asarray(src_vertices, dtype=np.int64)
    m = shape_src.vertex_areas[src_vertices] if src_weights is None else np.asarray(src_weights, float)
    return (m * (shape_src.area / m.sum()))[:, None] * shape_src.evecs[src_vertices, :k_src]
