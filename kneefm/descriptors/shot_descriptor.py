"""SHOT: Signature of Histograms of OrienTations (Tombari, Salti & Di Stefano, ECCV 2010), 352 dims.

For a feature point ``p`` with support ``{p_i : 0 < d_i = ||p_i - p|| <= R}`` (the other mesh
vertices within the radius, see :mod:`kneefm.descriptors.neighbourhoods`):

Local reference frame (LRF)
    ``M = sum_i (R - d_i) (p_i - p)(p_i - p)^T / sum_i (R - d_i)`` — a distance-weighted
    covariance centred on the feature point, not on the centroid. Its eigenvectors, by
    decreasing eigenvalue, are ``x``, ``y``, ``z`` up to sign. Signs of ``x`` and ``z``
    are disambiguated by the majority of the support: ``x`` is flipped when more
    neighbours have ``(p_i - p) . x < 0`` than ``> 0`` (same for ``z``); a tie is broken
    by the sign of ``sum_i (p_i - p) . x`` (left as the solver returns it if that is 0 too).
    Then ``y = z x x`` (a right-handed frame). The shape's normals are *not* used here.

Histogram
    A spherical support grid of 32 volumes — 8 azimuth sectors (45° each, from the local
    ``+x`` axis, counter-clockwise about ``z``) × 2 elevations (below / above the local
    ``xy`` plane) × 2 radial shells (split at ``R / 2``) — each holding an 11-bin histogram of
    ``cos(theta_i) = n_i . z``, the cosine between the neighbour's outward normal
    (``Shape.normals``) and the LRF ``z`` axis, binned uniformly on ``[-1, 1]``.
    Every neighbour's unit vote is spread by quadrilinear interpolation (the tensor product
    of linear interpolation between adjacent bin centres in cosine, azimuth, elevation and
    radius): the azimuth is periodic, the other three clamp at their ends, so every
    neighbour contributes exactly 1 to the histogram before normalisation. (Some public
    implementations add the four one-dimensional interpolation weights instead of multiplying
    them; the tensor product is what quadrilinear interpolation means.) The 352-vector is
    L2-normalised. The feature point itself is not part of its support (its offset is 0).

    Layout: ``desc[((a * 2 + e) * 2 + r) * 11 + c]`` for azimuth ``a`` (0..7), elevation
    ``e`` (0 = below), shell ``r`` (0 = inner) and cosine bin ``c`` (0 = cos -1).

Degenerate supports: a vertex with fewer than ``min_neighbors`` neighbours gets an all-zero
descriptor (with one warning giving the count); when more than half of the vertices do, a
:class:`~kneefm.errors.KneeFMError` says that the radius is too small for the mesh.

Known limitation (of SHOT itself): on smooth patches the support is nearly symmetric about the
``x`` axis, so the majority vote for its sign is close to a tie and can flip between two
meshings of one surface; the descriptor is then much more stable at the upper end of the
5–10 % radius range (see ``tests/descriptors/test_descriptors_invariance.py``).
``area_weighted=True`` (a mesh variant, not in the paper) weights every neighbour by its
vertex area, which helps on meshes of uneven density.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from kneefm.descriptors.neighbourhoods import check_support, radius_neighbours, support_radius
from kneefm.descriptors.registry import register_descriptor
from kneefm.geometry.shape import Shape

N_AZIMUTH, N_ELEVATION, N_RADIAL, N_COS = 8, 2, 2, 11
SHOT_DIM = N_AZIMUTH * N_ELEVATION * N_RADIAL * N_COS  # 352

# Implementation notes (the maths is the module docstring's; this is how it is evaluated fast, with
# the same results as the straightforward implementation kept in tests/descriptors/test_descriptors_shot.py).
# * Per-pair arrays are 1-D (one per coordinate); per-point quantities reach the pairs by
#   _PairGroups.spread (np.repeat: the pairs come grouped by point, from the CSR neighbour lists).
# * The frame is computed with the same floating-point operations in the same order as before:
#   per-point sums add the pairs one by one in neighbour order (as np.bincount does; here a CSR
#   indicator matrix times the per-pair terms) and projections are summed as np.einsum does. On
#   symmetric supports (regular grids) eigenvalues tie and projections vanish up to rounding, and
#   then rounding decides the frame; this keeps those frames as they were.
# * Linear interpolation between bin centres is written as "lower bin, fraction": with
#   t = u - 1/2 clamped to [0, n_bins - 1], bin floor(t) gets 1 - frac and bin floor(t) + 1 gets frac
#   (the same weights as |offset from the own bin's centre|, up to rounding). Cosine gets one padding
#   bin (index 11) so that floor(t) + 1 always exists; azimuth uses 10 "unrolled" sectors, position
#   s = azimuth * 8 / (2 pi) + 4.5 in [0.5, 8.5], whose bin k is sector (k + 3) mod 8.
# * The quadrilinear votes factor as (azimuth x cosine weights, 4 per pair, sparse: they pick the
#   bins) times (elevation x radius weights, 4 per pair, dense: every pair spreads over the 2 x 2
#   cells), so all histograms of a block are one sparse (points * 10 * 12, pairs) @ dense (pairs, 4)
#   product, instead of 16 index/weight arrays per pair.
_N_AZ_EXT, _N_COS_EXT = N_AZIMUTH + 2, N_COS + 1
_AZ_SHIFT = 4.5  # s = azimuth / (2 pi) * 8 + 4.5 in [0.5, 8.5]; unrolled bin k is sector (k + 3) mod 8


class _PairGroups:
    """Which point each neighbour pair belongs to: pair ``k`` of point ``rows[k]`` in ``[0, n_points)``.

    Built from ``rows`` (any order) or from ``counts`` (the pairs of point ``i`` are ``counts[i]``
    consecutive entries, point by point). Either way :meth:`sum` adds each point's pairs one after
    the other in pair order, as ``np.bincount`` does (so sums agree to the bit): by bincount, or by
    a CSR indicator matrix (pairs x 1.0) times the vector, which is faster.

    :meth:`scratch` hands out per-pair work arrays; with a ``pool`` (dict) shared by the blocks
    of one shape they are allocated once, not per block (fresh memory costs page faults).
    """

    def __init__(self, n_points: int, rows: np.ndarray | None = None, counts: np.ndarray | None = None,
                 pool: dict | None = None):
        self.n_points = int(n_points)
        self.counts = None if counts is None else np.asarray(counts, dtype=np.int64)
        self._rows = None if rows is None else np.asarray(rows, dtype=np.int64)
        self._pool = pool
        self._indicator = None
        if self.counts is not None:
            indptr = np.zeros(self.n_points + 1, dtype=np.int64)
            np.cumsum(self.counts, out=indptr[1:])
            self.n_pairs = int(indptr[-1])
            ones = self.scratch("ones", fill=1.0)
            self._indicator = sp.csr_matrix((ones, self.scratch("arange", dtype=np.int64, fill="arange"), indptr),
                                            shape=(self.n_points, self.n_pairs))
        else:
            self.n_pairs = len(self._rows)

    def scratch(self, name: str, width: int | None = None, dtype=np.float64, fill=None) -> np.ndarray:
        """An (m,) or (m, width) work array; ``fill``: None (garbage), a number, or "arange" (0..m-1)."""
        m = self.n_pairs
        tail = () if width is None else (width,)
        if self._pool is None:
            buf = None
        else:
            buf = self._pool.get(name)
            if buf is not None and (len(buf) < m or buf.shape[1:] != tail or buf.dtype != dtype):
                buf = None
        if buf is None:
            buf = np.empty((m,) + tail, dtype=dtype)
            if fill is not None:
                buf[:] = np.arange(m) if fill == "arange" else fill
            if self._pool is not None:
                self._pool[name] = buf
        return buf[:m]

    def spread(self, per_point: np.ndarray) -> np.ndarray:
        """(n_points,) -> (m,): every pair gets its point's value."""
        if self.counts is not None:
            return np.repeat(per_point, self.counts)
        return per_point[self._rows]

    def sum(self, per_pair: np.ndarray) -> np.ndarray:
        """(m,) -> (n_points,) float64: the sum over each point's pairs, in pair order (0 without pairs)."""
        if self._indicator is None:
            return np.bincount(self._rows, weights=per_pair, minlength=self.n_points)
        return self._indicator @ np.asarray(per_pair, dtype=np.float64)


def local_reference_frames(offsets: np.ndarray, dist: np.ndarray, rows: np.ndarray, n_points: int,
                           radius: float, pair_weights: np.ndarray | None = None) -> np.ndarray:
    """SHOT local reference frames from the support offsets of each point.

    Shapes:
        offsets: (m, 3) ``p_j - p_i`` for each (point i, neighbour j) pair; dist: (m,) their
        norms; rows: (m,) the point index ``i`` of each pair, in ``[0, n_points)``
        pair_weights: optional (m,) extra weight of each neighbour (its vertex area for the
        area-weighted variant) in the covariance and in the sign votes; None = 1
        -> frames (n_points, 3, 3), rows ``x``, ``y``, ``z`` (so ``frames[i] @ v`` gives local
        coordinates). Points without support get an arbitrary orthonormal frame.
    """
    offsets = np.asarray(offsets, dtype=np.float64)
    o = tuple(np.ascontiguousarray(offsets[:, k]) for k in range(3))
    frames, _ = _frames_and_local(o, np.asarray(dist, dtype=np.float64), _PairGroups(n_points, rows=rows),
                                  radius, pair_weights)
    return frames


def _frames_and_local(o: tuple[np.ndarray, np.ndarray, np.ndarray], dist: np.ndarray, groups: _PairGroups,
                      radius: float, pair_weights: np.ndarray | None
                      ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """LRFs (see :func:`local_reference_frames`) and the offsets in them.

    Shapes: o: three (m,) offset coordinates; dist (m,) -> frames (n_points, 3, 3), and the
    local coordinates ``(x_k, y_k, z_k)`` of every offset, three (m,) arrays.
    """
    w = np.subtract(radius, dist, out=groups.scratch("w"))
    if pair_weights is not None:
        w *= pair_weights
    wsum = groups.sum(w)
    cov = np.empty((groups.n_points, 3, 3))
    wa, wab = groups.scratch("wa"), groups.scratch("wab")
    for a in range(3):
        np.multiply(w, o[a], out=wa)
        for b in range(a, 3):
            cov[:, a, b] = cov[:, b, a] = groups.sum(np.multiply(wa, o[b], out=wab))
    cov /= np.where(wsum > 0, wsum, 1.0)[:, None, None]
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues; columns are eigenvectors
    x_axis, local_x = _majority_sign(vecs[:, :, 2], o, groups, pair_weights)
    z_axis, local_z = _majority_sign(vecs[:, :, 0], o, groups, pair_weights)
    y_axis = np.cross(z_axis, x_axis)
    return np.stack([x_axis, y_axis, z_axis], axis=1), (local_x, _project(o, y_axis, groups), local_z)


def _norm3(o: tuple[np.ndarray, np.ndarray, np.ndarray], work: np.ndarray) -> np.ndarray:
    """(m,) ``sqrt((x^2 + y^2) + z^2)``, the order of operations of ``np.linalg.norm(offsets, axis=1)``."""
    dist = o[0] * o[0]
    dist += np.multiply(o[1], o[1], out=work)
    dist += np.multiply(o[2], o[2], out=work)
    return np.sqrt(dist, out=dist)


def _project(o: tuple[np.ndarray, np.ndarray, np.ndarray], axis: np.ndarray, groups: _PairGroups) -> np.ndarray:
    """(m,) ``o_k . axis[point of k]`` for per-point axes (n_points, 3).

    Summed as ``(o_x a_x + o_z a_z) + o_y a_y``, the order of ``np.einsum("mj,mj->m")`` with
    numpy's AVX2 kernels, so that signs of projections that are 0 up to rounding (on symmetric
    supports) come out as they did with einsum.
    """
    proj = o[0] * groups.spread(axis[:, 0])
    term = groups.scratch("term")
    proj += np.multiply(o[2], groups.spread(axis[:, 2]), out=term)
    proj += np.multiply(o[1], groups.spread(axis[:, 1]), out=term)
    return proj


def _majority_sign(axis: np.ndarray, o: tuple[np.ndarray, np.ndarray, np.ndarray], groups: _PairGroups,
                   pair_weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Flip ``axis[i]`` so that most support offsets of point ``i`` lie on its positive side.

    Each neighbour votes with the sign of its projection (times its weight, if given); a tie
    is broken by the sign of the summed projections. Returns the flipped axes (n_points, 3) and
    the (m,) projections of the offsets on them.
    """
    proj = _project(o, axis, groups)
    vote = np.sign(proj, out=groups.scratch("vote"))
    if pair_weights is not None:
        vote *= pair_weights
    votes, tie_break = groups.sum(vote), groups.sum(proj)
    sign = np.where(votes != 0, np.sign(votes), np.where(tie_break < 0, -1.0, 1.0))
    proj *= groups.spread(sign)
    return axis * sign[:, None], proj


def shot_histograms(local: np.ndarray, dist: np.ndarray, cosines: np.ndarray, rows: np.ndarray,
                    n_points: int, radius: float, pair_weights: np.ndarray | None = None) -> np.ndarray:
    """Un-normalised SHOT histograms from neighbours in local coordinates.

    Shapes:
        local: (m, 3) neighbour offsets in the point's LRF; dist: (m,); cosines: (m,)
        ``n_j . z_i``; rows: (m,) point index in ``[0, n_points)``; pair_weights: optional (m,)
        vote of each neighbour (None = 1) -> (n_points, 352) float64.
    """
    local = np.asarray(local, dtype=np.float64)
    return _histograms(tuple(local[:, k] for k in range(3)), np.asarray(dist, dtype=np.float64),
                       np.asarray(cosines, dtype=np.float64), _PairGroups(n_points, rows=rows), radius,
                       pair_weights)


def _floor_fraction(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(m,) ``t >= 0`` -> (m,) ``floor(t)`` (float), and ``t - floor(t)`` (computed in place of ``t``)."""
    lower = np.floor(t)
    t -= lower
    return lower, t


def _azimuth_position(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(m,) ``atan2(y, x) * 8 / (2 pi) + 4.5`` in ``[0.5, 8.5]``: the unrolled azimuth coordinate.

    As ``atan(y / x)`` plus a half turn (``+-4``) where ``x < 0`` (about twice as fast as
    ``np.arctan2``, equal to it up to rounding); ``np.arctan2`` where some ``x`` is exactly 0.
    """
    if not np.all(x):
        s = np.arctan2(y, x)
        s *= N_AZIMUTH / (2 * np.pi)
    else:
        s = y / x
        np.arctan(s, out=s)
        s *= N_AZIMUTH / (2 * np.pi)
        half_turn = np.copysign(N_AZIMUTH / 2, y)
        half_turn *= x < 0
        s += half_turn
    s += _AZ_SHIFT
    return s


def _outer_2x2(f: np.ndarray, g: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Linear-interpolation weights ``(1 - f, f)`` x ``(1 - g, g)`` of every pair -> out (m, 4), column ``2 i + j``.

    ``(1 - f)(1 - g)`` is formed as ``(1 - f) - (1 - f) g`` (equal up to rounding).
    """
    np.multiply(f, g, out=out[:, 3])
    np.subtract(f, out[:, 3], out=out[:, 2])
    one_minus_f = 1.0 - f
    np.multiply(one_minus_f, g, out=out[:, 1])
    np.subtract(one_minus_f, out[:, 1], out=out[:, 0])
    return out


def _histograms(local: tuple[np.ndarray, np.ndarray, np.ndarray], dist: np.ndarray, cosines: np.ndarray,
                groups: _PairGroups, radius: float, pair_weights: np.ndarray | None) -> np.ndarray:
    """:func:`shot_histograms` on three (m,) local coordinates and a pair grouping -> (n_points, 352)."""
    m, n_points = len(dist), groups.n_points
    # azimuth: unrolled position s in [0.5, 8.5] -> bins k, k + 1 of 10 (periodic sectors, folded below)
    k_az, f_az = _floor_fraction(_azimuth_position(local[0], local[1]))
    # cosine of the normal with z: u = (cos + 1) / 2 * 11, t = u - 1/2 clamped to [0, 10]; bins c, c + 1 of 12
    t = cosines * (0.5 * N_COS)
    t += 0.5 * N_COS - 0.5
    np.clip(t, 0.0, N_COS - 1.0, out=t)
    k_cos, f_cos = _floor_fraction(t)
    # elevation in [-pi/2, pi/2]: u = (elevation / pi + 1/2) * 2; weight of "above" = u - 1/2 clamped to [0, 1]
    f_el = local[2] / dist
    np.clip(f_el, -1.0, 1.0, out=f_el)
    np.arcsin(f_el, out=f_el)
    f_el *= N_ELEVATION / np.pi
    f_el += 0.5 * N_ELEVATION - 0.5
    np.clip(f_el, 0.0, 1.0, out=f_el)
    # radius: u = d / R * 2, weight of the outer shell = u - 1/2 clamped to [0, 1]
    f_rad = dist * (N_RADIAL / radius)
    f_rad -= 0.5
    np.clip(f_rad, 0.0, 1.0, out=f_rad)
    # sparse factor: the (azimuth bin, cosine bin) cells of every pair, 4 each, with their weights
    index_dtype = np.int32 if max(4 * m, n_points * _N_AZ_EXT * _N_COS_EXT) < 2**31 else np.int64
    k_az *= _N_COS_EXT
    k_az += k_cos
    k_az += groups.spread(np.arange(n_points, dtype=np.float64) * (_N_AZ_EXT * _N_COS_EXT))
    base = k_az.astype(index_dtype)
    indices = groups.scratch("indices", 4, index_dtype)
    for q, offset in enumerate((0, 1, _N_COS_EXT, _N_COS_EXT + 1)):
        np.add(base, offset, out=indices[:, q])
    votes = sp.csc_matrix((_outer_2x2(f_az, f_cos, groups.scratch("sparse", 4)).ravel(), indices.ravel(),
                           np.arange(0, 4 * m + 1, 4, dtype=index_dtype)),
                          shape=(n_points * _N_AZ_EXT * _N_COS_EXT, m))
    # dense factor: the (elevation, radius) cell weights, column e * 2 + r
    dense = _outer_2x2(f_el, f_rad, groups.scratch("dense", 4))
    if pair_weights is not None:
        dense *= pair_weights[:, None]
    ext = np.asarray(votes @ dense).reshape(n_points, _N_AZ_EXT, _N_COS_EXT, N_ELEVATION * N_RADIAL)
    # fold the 10 unrolled azimuth bins (k -> sector (k + 3) mod 8), drop the padding cosine bin
    ext = ext[:, :, :N_COS].transpose(0, 1, 3, 2)
    hist = np.empty((n_points, N_AZIMUTH, N_ELEVATION * N_RADIAL, N_COS))
    hist[:, :5] = ext[:, 5:10]
    hist[:, 5:] = ext[:, 2:5]
    hist[:, 3:5] += ext[:, 0:2]
    return hist.reshape(n_points, SHOT_DIM)


@register_descriptor("shot")
def shot(shape: Shape, radius: float | None = None, radius_rel: float | None = None, min_neighbors: int = 5,
         area_weighted: bool = False, chunk_pairs: int = 50_000) -> np.ndarray:
    """SHOT-352 at every vertex, with the other vertices as support (see the module docstring).

    ``radius`` is the support radius in mm; otherwise ``radius_rel * sqrt(area)`` (default
    ``radius_rel`` 0.10). Work is done in chunks of about ``chunk_pairs`` neighbour pairs.

    ``area_weighted=True`` is a mesh variant (not in Tombari et al.): every neighbour's weight in
    the covariance, in the sign votes and in the histogram is multiplied by its lumped vertex
    area, so that the sums approximate surface integrals and depend less on the sampling
    density of the mesh.

    Shapes:
        shape with n vertices -> (n, 352) float32, rows of unit L2 norm (zero rows for vertices
        with fewer than ``min_neighbors`` neighbours).
    """
    verts = np.asarray(shape.verts, dtype=np.float64)
    normals = np.asarray(shape.normals, dtype=np.float64)
    n = verts.shape[0]
    area = np.asarray(shape.vertex_areas, dtype=np.float64) / shape.area * n if area_weighted else None
    r = support_radius(shape, radius, radius_rel)
    indptr, nbr = radius_neighbours(verts, r)
    counts = np.diff(indptr)
    sparse = check_support(counts, min_neighbors, r, "SHOT", shape)
    v = tuple(np.ascontiguousarray(verts[:, k]) for k in range(3))
    nv = tuple(np.ascontiguousarray(normals[:, k]) for k in range(3))
    out = np.zeros((n, SHOT_DIM), dtype=np.float32)
    pool: dict = {}  # work arrays shared by the blocks
    start = 0
    while start < n:
        # the largest block of points [start, stop) with at most chunk_pairs pairs (at least one point)
        stop = int(np.searchsorted(indptr, indptr[start] + chunk_pairs, side="right")) - 1
        stop = min(max(stop, start + 1), n)
        cols = nbr[indptr[start]:indptr[stop]]
        groups = _PairGroups(stop - start, counts=counts[start:stop], pool=pool)
        o = tuple(np.subtract(vk[cols], groups.spread(vk[start:stop]), out=groups.scratch(f"offset{k}"))
                  for k, vk in enumerate(v))
        dist = _norm3(o, groups.scratch("square"))
        pw = area[cols] if area is not None else None
        frames, local = _frames_and_local(o, dist, groups, r, pw)
        cosines = _project(tuple(nk[cols] for nk in nv), frames[:, 2], groups)
        hist = _histograms(local, dist, cosines, groups, r, pw)
        norm = np.linalg.norm(hist, axis=1, keepdims=True)
        out[start:stop] = hist / np.where(norm > 0, norm, 1.0)
        start = stop
    out[sparse] = 0.0
    return out
