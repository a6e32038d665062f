"""Geodesic distances on a triangle mesh by the heat method (Crane, Weischedel & Wardetzky 2013).

For a source vertex ``s``, with the cotangent stiffness ``W`` and lumped mass ``M`` (as in
:mod:`kneefm.geometry.laplacian`, but of the intrinsic Delaunay triangulation of the mesh, see
:func:`intrinsic_delaunay`) and ``t = (mean edge length of that triangulation)^2``:

1. heat step        ``(M + t W) u = delta_s``                       (one backward-Euler step)
2. direction field  ``X_f = -grad u_f / |grad u_f|`` on every face  (``X_f = 0`` where ``grad u_f = 0``)
3. Poisson step     ``W phi = b``,  ``b_i = -sum_f A_f grad(hat_i)_f . X_f``, i.e. the least-squares
                    fit ``min_phi sum_f A_f |grad phi_f - X_f|^2`` (``b`` is Crane's integrated
                    divergence with the sign of the PSD ``W``)
4. shift            ``phi -= phi(s)``, so that the distance is 0 at the source.

``W`` is singular (constants); the Poisson step pins one vertex per connected component
(``phi = 0`` there, row and column replaced by the identity), which is exact: ``b`` sums to zero
over every component, so the dropped equation is implied by the others. Vertices in another
component than the source are unreachable and get ``inf``.

Both matrices are factorised once (SuperLU, symmetric mode: ``P A P^T = L U``); every batch of
sources is solved as one block of right-hand sides by level-scheduled triangular solves (rows
whose dependencies are all solved form a level and are solved together with one sparse x dense
product), with the nearly dense trailing block of the factor solved by a dense triangular solve.

The intrinsic Delaunay triangulation matters: quadric-decimated phantom meshes have triangles
with angles up to ~177 deg, and there the plain cotangent heat method returns distances far below
the Euclidean ones (about 36 % too short on average on a phantom FC). potpourri3d's default
("robust") solver also works on an intrinsic Delaunay triangulation; the two agree to ~1e-4 of
the largest distance (``tests/geometry/test_geodesics.py``, ``experiments/geodesics_speed.py``).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from kneefm.errors import KneeFMError

#: right-hand sides are solved in blocks of at most this many entries of the (2 f, block) gradient
_BLOCK_ENTRIES = 1 << 21


class _BlockCholesky:
    """``A x = b`` for a sparse symmetric positive-definite ``A``, many right-hand sides at a time.

    SuperLU in symmetric mode with diagonal pivots gives ``A[p][:, p] = L U`` with ``U = D L^T``
    (``L`` unit lower triangular, ``D = diag(U)``), so ``x = P^T L^-T D^-1 L^-1 P b``.
    The triangular solves are level scheduled: level 0 holds the rows of ``L`` without
    off-diagonal entries, level ``k`` the rows whose dependencies all lie in levels ``< k``; the
    rows of one level are solved together with one sparse x dense product, forward in increasing
    and backward (``L^T``) in decreasing level order. Levels with fewer than ``min_rows`` rows (the
    nearly dense top of the elimination tree) and all after them form a trailing block that is
    solved densely (LAPACK ``trtrs``).

    Shapes: A (n, n); ``solve(B (n, k))`` -> (n, k).
    """

    def __init__(self, A: sp.spmatrix, min_rows: int = 8):
        n = A.shape[0]
        lu = spla.splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options=dict(SymmetricMode=True))
        d = lu.U.diagonal()
        if not np.array_equal(lu.perm_r, lu.perm_c) or np.any(d <= 0):
            raise KneeFMError("the heat-method operator is not symmetric positive definite "
                              "(degenerate or inverted triangles?)")
        L = lu.L.tocsr()
        off = sp.tril(L, k=-1, format="csr")
        indptr, indices = off.indptr.tolist(), off.indices.tolist()
        level = [0] * n
        for i in range(n):
            lo, hi = indptr[i], indptr[i + 1]
            if hi > lo:
                level[i] = max(map(level.__getitem__, indices[lo:hi])) + 1
        level = np.asarray(level, dtype=np.int64)
        counts = np.bincount(level)
        few = np.flatnonzero(counts < min_rows)
        cut = int(few[0]) if len(few) else len(counts)      # levels >= cut: the dense trailing block
        order = np.argsort(level, kind="stable")
        offp = off[order][:, order].tocsr()                 # strictly lower triangular in level order
        offp_t = offp.T.tocsr()
        self.n_head = h = int(np.sum(level < cut))
        bounds = np.searchsorted(level[order][:h], np.arange(cut + 1))
        self.forward = [(int(s), int(e), offp[s:e, :s].tocsr()) for s, e in zip(bounds[:-1], bounds[1:])]
        self.backward = [(int(s), int(e), offp_t[s:e, e:h].tocsr()) for s, e in zip(bounds[:-1], bounds[1:])]
        self.tail_head = offp[h:, :h].tocsr()
        self.head_tail = offp_t[:h, h:].tocsr()
        self.tail = offp[h:, h:].toarray() + np.eye(n - h)   # unit lower triangular
        # (P b)[i] = b[perm_r^-1[i]]; the solve runs on rows [perm_r^-1][order]
        self.rows = np.argsort(lu.perm_r)[order]
        self.inv_d = (1.0 / d[order])[:, None]

    def solve(self, B: np.ndarray) -> np.ndarray:
        h = self.n_head
        X = B[self.rows]                                     # a copy, overwritten in place
        for s, e, block in self.forward[1:]:                 # level 0: x = b
            X[s:e] -= block @ X[:s]
        if h < len(X):
            X[h:] = sla.solve_triangular(self.tail, X[h:] - self.tail_head @ X[:h], lower=True,
                                         unit_diagonal=True, check_finite=False)
        X *= self.inv_d
        if h < len(X):
            X[h:] = sla.solve_triangular(self.tail, X[h:], lower=True, trans="T", unit_diagonal=True,
                                         check_finite=False)
            X[:h] -= self.head_tail @ X[h:]
        for s, e, block in reversed(self.backward[:-1]):     # the last level has nothing after it
            X[s:e] -= block @ X[e:h]
        out = np.empty_like(X)
        out[self.rows] = X
        return out


def _halfedge_twins(faces: np.ndarray) -> np.ndarray:
    """Twin of every halfedge ``3 f + c`` (from ``faces[f, c]`` to ``faces[f, (c + 1) % 3]``).

    Shapes: faces (f, 3) -> (3 f,) int64, -1 on boundary and non-manifold edges.
    """
    tail = faces.ravel()
    head = faces[:, [1, 2, 0]].ravel()
    key = np.minimum(tail, head) * (int(faces.max()) + 1) + np.maximum(tail, head)
    order = np.argsort(key, kind="stable")
    k = key[order]
    twin = np.full(len(key), -1, dtype=np.int64)
    starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    sizes = np.diff(np.r_[starts, len(k)])
    pair = starts[sizes == 2]
    a, b = order[pair], order[pair + 1]
    ok = tail[a] == head[b]                                    # consistently oriented
    twin[a[ok]], twin[b[ok]] = b[ok], a[ok]
    return twin


def _corner_cotangents(lengths: np.ndarray) -> np.ndarray:
    """Cotangent of the angle opposite every halfedge, from the edge lengths of its triangle.

    Shapes: lengths (f, 3), ``lengths[f, c]`` the length of halfedge ``3 f + c`` -> (f, 3).
    """
    a, b, c = lengths[:, 0], lengths[:, 1], lengths[:, 2]
    s = 0.5 * (a + b + c)
    area = np.sqrt(np.maximum(s * (s - a) * (s - b) * (s - c), 0.0))
    l2 = lengths ** 2
    num = l2[:, [1, 2, 0]] + l2[:, [2, 0, 1]] - l2             # (b^2 + c^2 - a^2, ...) opposite a, b, c
    return num / np.maximum(4.0 * area, 1e-300)[:, None]


def intrinsic_delaunay(verts: np.ndarray, faces: np.ndarray, mollify: float = 1e-5
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Intrinsic Delaunay triangulation by edge flips (Fisher, Springborn, Bobenko & Schroeder 2006).

    Edge lengths are first mollified (Sharp & Crane 2020): all are increased by the smallest
    ``eps >= 0`` for which every triangle inequality holds with margin ``mollify * mean length``.
    Then every interior edge whose opposite angles sum to more than pi (``cot a + cot b < 0``) is
    flipped, in the intrinsic metric (the new edge's length from laying the two triangles out in
    the plane), until none is left. The surface metric is unchanged; the cotangent Laplacian of
    the result has non-negative edge weights. Flips that would make a triangle with a repeated
    vertex are skipped.

    Shapes: verts (n, 3), faces (f, 3) -> faces (f, 3) int64 (same vertices), lengths (f, 3)
    (``lengths[f, c]`` from corner ``c`` to corner ``(c + 1) % 3``), twins (3 f,) of the halfedges
    ``3 f + c`` (-1 on the boundary), number of flips.
    """
    tail = faces.astype(np.int64).ravel()
    lengths = np.linalg.norm(verts[faces[:, [1, 2, 0]]] - verts[faces], axis=2)
    delta = mollify * float(np.mean(lengths))
    slack = lengths[:, [1, 2, 0]] + lengths[:, [2, 0, 1]] - lengths
    lengths = lengths + max(0.0, float(np.max(delta - slack)))
    twin = _halfedge_twins(faces)
    cot = _corner_cotangents(lengths).ravel()
    has = twin >= 0
    bad = np.flatnonzero(has & (np.arange(len(twin)) < twin))
    bad = bad[cot[bad] + cot[twin[bad]] < -1e-10]
    if len(bad) == 0:
        return faces.astype(np.int64), lengths, twin, 0
    T, L, V = twin.tolist(), lengths.ravel().tolist(), tail.tolist()
    stack = bad.tolist()

    def cot_opposite(h: int) -> float:
        f3 = h - h % 3
        c, a, b = L[h], L[f3 + (h + 1) % 3], L[f3 + (h + 2) % 3]
        s = 0.5 * (a + b + c)
        area2 = s * (s - a) * (s - b) * (s - c)
        return (a * a + b * b - c * c) / (4.0 * max(area2, 1e-300) ** 0.5)

    flips, max_flips = 0, 50 * len(tail)
    while stack and flips < max_flips:
        h = stack.pop()
        t = T[h]
        if t < 0 or cot_opposite(h) + cot_opposite(t) >= -1e-10:
            continue
        f3, g3 = h - h % 3, t - t % 3
        h1, h2 = f3 + (h + 1) % 3, f3 + (h + 2) % 3
        t1, t2 = g3 + (t + 1) % 3, g3 + (t + 2) % 3
        i, j, k, l_ = V[h], V[h1], V[h2], V[t2]
        if k == l_:
            continue
        c = L[h]
        l_ik, l_jk, l_il, l_jl = L[h2], L[h1], L[t1], L[t2]
        kx = (c * c + l_ik * l_ik - l_jk * l_jk) / (2.0 * c)
        ky = max(l_ik * l_ik - kx * kx, 0.0) ** 0.5
        lx = (c * c + l_il * l_il - l_jl * l_jl) / (2.0 * c)
        ly = -max(l_il * l_il - lx * lx, 0.0) ** 0.5
        new = ((kx - lx) ** 2 + (ky - ly) ** 2) ** 0.5
        o_h1, o_h2, o_t1, o_t2 = T[h1], T[h2], T[t1], T[t2]
        # face f -> (k, i, l), face g -> (l, j, k); halfedges 3f+2 and 3g+2 are the new edge
        V[f3], V[f3 + 1], V[f3 + 2] = k, i, l_
        V[g3], V[g3 + 1], V[g3 + 2] = l_, j, k
        L[f3], L[f3 + 1], L[f3 + 2] = l_ik, l_il, new
        L[g3], L[g3 + 1], L[g3 + 2] = l_jl, l_jk, new
        for here, other in ((f3, o_h2), (f3 + 1, o_t1), (g3, o_t2), (g3 + 1, o_h1)):
            T[here] = other
            if other >= 0:
                T[other] = here
        T[f3 + 2], T[g3 + 2] = g3 + 2, f3 + 2
        stack.extend((f3, f3 + 1, g3, g3 + 1))
        flips += 1
    return np.asarray(V, dtype=np.int64).reshape(-1, 3), np.asarray(L).reshape(-1, 3), np.asarray(T), flips


def _gradient_operator(faces: np.ndarray, lengths: np.ndarray, n: int) -> tuple[sp.csr_matrix, np.ndarray]:
    """Per-face gradient of piecewise-linear functions in an orthonormal frame of each face.

    Face ``(i0, i1, i2)`` is laid out from its edge lengths as ``q0 = 0``, ``q1 = (x1, 0)``,
    ``q2 = (x2, y2)``; ``grad u = E^-1 (u1 - u0, u2 - u0)`` with ``E = [[x1, 0], [x2, y2]]``.
    Degenerate faces (zero area) get zero rows.

    Shapes: faces (f, 3), lengths (f, 3) (``lengths[f, c]`` from corner ``c`` to ``c + 1``)
    -> G (2 f, n) csr, rows ``[0, f)`` the first and ``[f, 2 f)`` the second frame component;
    areas (f,). ``G.T @ diag(tile(areas, 2)) @ G`` is the cotangent stiffness ``W`` of
    :func:`kneefm.geometry.laplacian.cotangent_laplacian`.
    """
    f = len(faces)
    x1, l12, l20 = lengths[:, 0], lengths[:, 1], lengths[:, 2]
    x2 = (x1 * x1 + l20 * l20 - l12 * l12) / (2.0 * np.where(x1 > 0, x1, 1.0))
    y2 = np.sqrt(np.maximum(l20 * l20 - x2 * x2, 0.0))
    areas = 0.5 * x1 * y2
    ok = areas > 1e-12 * max(float(np.max(areas, initial=0.0)), 1e-300)
    inv_x1 = np.where(ok, 1.0 / np.where(ok, x1, 1.0), 0.0)
    inv_y2 = np.where(ok, 1.0 / np.where(ok, y2, 1.0), 0.0)
    r = x2 * inv_x1
    gx = np.stack([-inv_x1, inv_x1, np.zeros(f)], axis=1)
    gy = np.stack([(r - 1.0) * inv_y2, -r * inv_y2, inv_y2], axis=1)
    rows = np.concatenate([np.repeat(np.arange(f), 3), np.repeat(np.arange(f, 2 * f), 3)])
    cols = np.concatenate([faces.ravel(), faces.ravel()])
    G = sp.csr_matrix((np.concatenate([gx.ravel(), gy.ravel()]), (rows, cols)), shape=(2 * f, n))
    return G, np.where(ok, areas, 0.0)


class GeodesicSolver:
    """Pre-factored heat-method solver for one mesh; distances in the mesh's units (mm).

    See the module docstring for the method. ``t_coef`` scales the heat time
    ``t = t_coef * h^2`` (``h`` the mean edge length; 1 as in Crane et al.).

    Shapes:
        verts (n, 3), faces (f, 3); ``distances(sources (s,))`` -> (s, n) float64, row ``r`` the
        distances from ``sources[r]`` (``inf`` on other connected components).
    """

    def __init__(self, verts: np.ndarray, faces: np.ndarray, t_coef: float = 1.0, delaunay: bool = True):
        verts = np.asarray(verts, dtype=np.float64)
        faces = np.asarray(faces)
        if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) < 3 or not np.all(np.isfinite(verts)):
            raise KneeFMError(f"geodesics need finite vertices of shape (n >= 3, 3), got {verts.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0 or not np.issubdtype(faces.dtype, np.integer):
            raise KneeFMError(f"geodesics need integer triangles of shape (f >= 1, 3), got {faces.shape} "
                              f"{faces.dtype}")
        faces = faces.astype(np.int64)
        self.n = n = len(verts)
        if faces.min() < 0 or faces.max() >= n:
            raise KneeFMError(f"face indices must lie in [0, {n}), got [{faces.min()}, {faces.max()}]")
        if delaunay:
            tri, lengths, twin, self.n_flips = intrinsic_delaunay(verts, faces)
        else:
            tri, lengths, twin, self.n_flips = (faces, np.linalg.norm(verts[faces[:, [1, 2, 0]]] - verts[faces], axis=2),
                                                _halfedge_twins(faces), 0)
        # t = (mean edge length of the triangulation used)^2, every interior edge once
        per_edge = np.where(twin >= 0, 0.5, 1.0)
        h = float(np.sum(lengths.ravel() * per_edge) / np.sum(per_edge))
        self.t = float(t_coef) * h * h
        G, areas = _gradient_operator(tri, lengths, n)
        mass = np.bincount(tri.ravel(), weights=np.repeat(areas / 3.0, 3), minlength=n)   # lumped mass
        if np.any(mass <= 0):
            raise KneeFMError(f"{int(np.sum(mass <= 0))} vertices belong to no triangle of positive area; "
                              "geodesic distances are undefined there")
        A2 = sp.diags(np.tile(areas, 2))
        W = (G.T @ A2 @ G).tocsr()                                  # cotangent stiffness of `tri`
        self._grad = G
        self._div = (-(G.T @ A2)).tocsr()                           # b = div @ (grad u / |grad u|)
        self._heat = _BlockCholesky(sp.diags(mass) + self.t * W)
        e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        self.n_components, self._component = connected_components(
            sp.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)), directed=False)
        pins = np.unique(self._component, return_index=True)[1]
        keep = np.ones(n)
        keep[pins] = 0.0
        K = sp.diags(keep)
        self._pins = pins
        self._poisson = _BlockCholesky(K @ W @ K + sp.diags(1.0 - keep))

    def distances(self, sources) -> np.ndarray:
        sources = np.atleast_1d(np.asarray(sources))
        if sources.ndim != 1 or (sources.size and not np.issubdtype(sources.dtype, np.integer)):
            raise KneeFMError(f"sources must be a 1-d array of vertex indices, got {sources.dtype} "
                              f"{sources.shape}")
        sources = sources.astype(np.int64)
        if sources.size and (sources.min() < 0 or sources.max() >= self.n):
            raise KneeFMError(f"source vertex out of range [0, {self.n})")
        out = np.empty((len(sources), self.n))
        block = max(1, _BLOCK_ENTRIES // self._grad.shape[0])
        for start in range(0, len(sources), block):
            src = sources[start:start + block]
            out[start:start + len(src)] = self._solve_block(src).T
        return out

    def _solve_block(self, src: np.ndarray) -> np.ndarray:
        """Distances from each of ``src (k,)`` as the columns of an (n, k) array."""
        k = len(src)
        delta = np.zeros((self.n, k))
        delta[src, np.arange(k)] = 1.0
        u = self._heat.solve(delta)                               # (n, k)
        g = self._grad @ u                                        # (2 f, k): both frame components
        f = g.shape[0] // 2
        inv = np.hypot(g[:f], g[f:])
        np.maximum(inv, np.finfo(float).tiny, out=inv)            # grad u = 0 -> X = 0
        np.reciprocal(inv, out=inv)
        g[:f] *= inv
        g[f:] *= inv
        b = self._div @ g                                         # (n, k), sums to 0 per component
        b[self._pins] = 0.0
        phi = self._poisson.solve(b)
        phi -= phi[src, np.arange(k)][None, :]
        if self.n_components > 1:
            phi[self._component[:, None] != self._component[src][None, :]] = np.inf
        return phi
