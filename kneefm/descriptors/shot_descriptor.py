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

from kneefm.descriptors.neighbourhoods import check_support, radius_neighbours, support_radius
from kneefm.descriptors.registry import register_descriptor
from kneefm.geometry.shape import Shape

N_AZIMUTH, N_ELEVATION, N_RADIAL, N_COS = 8, 2, 2, 11
SHOT_DIM = N_AZIMUTH * N_ELEVATION * N_RADIAL * N_COS  # 352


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
    w = radius - dist if pair_weights is None else (radius - dist) * pair_weights
    wsum = np.bincount(rows, weights=w, minlength=n_points)
    cov = np.empty((n_points, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            cov[:, a, b] = np.bincount(rows, weights=w * offsets[:, a] * offsets[:, b], minlength=n_points)
            cov[:, b, a] = cov[:, a, b]
    cov /= np.where(wsum > 0, wsum, 1.0)[:, None, None]
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues; columns are eigenvectors
    x_axis = _majority_sign(vecs[:, :, 2], offsets, rows, n_points, pair_weights)
    z_axis = _majority_sign(vecs[:, :, 0], offsets, rows, n_points, pair_weights)
    y_axis = np.cross(z_axis, x_axis)
    return np.stack([x_axis, y_axis, z_axis], axis=1)


def _majority_sign(axis: np.ndarray, offsets: np.ndarray, rows: np.ndarray, n_points: int,
                   pair_weights: np.ndarray | None = None) -> np.ndarray:
    """Flip ``axis[i]`` so that most support offsets of point ``i`` lie on its positive side.

    Each neighbour votes with the sign of its projection (times its weight, if given); a tie
    is broken by the sign of the summed projections.
    """
    proj = np.einsum("mj,mj->m", offsets, axis[rows])
    vote = np.sign(proj) if pair_weights is None else np.sign(proj) * pair_weights
    votes = np.bincount(rows, weights=vote, minlength=n_points)
    tie_break = np.bincount(rows, weights=proj, minlength=n_points)
    sign = np.where(votes != 0, np.sign(votes), np.where(tie_break < 0, -1.0, 1.0))
    return axis * sign[:, None]


def _linear_bins(u: np.ndarray, n_bins: int, periodic: bool) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of coordinate ``u`` (bin ``b`` covers ``[b, b + 1)``) between bin centres.

    Shapes: u (m,) -> bins (m, 2) int64, weights (m, 2) summing to 1 per row. Non-periodic
    coordinates are clamped (beyond the first / last centre everything goes to that bin).
    """
    b = np.floor(u).astype(np.int64)
    b = np.mod(b, n_bins) if periodic else np.clip(b, 0, n_bins - 1)
    frac = u - np.floor(u) if periodic else u - b
    delta = frac - 0.5  # offset from the own bin's centre, in [-0.5, 0.5]
    other = b + np.where(delta >= 0, 1, -1)
    if periodic:
        other = np.mod(other, n_bins)
    else:
        other = np.clip(other, 0, n_bins - 1)
    w_other = np.abs(delta)
    return np.stack([b, other], axis=1), np.stack([1.0 - w_other, w_other], axis=1)


def shot_histograms(local: np.ndarray, dist: np.ndarray, cosines: np.ndarray, rows: np.ndarray,
                    n_points: int, radius: float, pair_weights: np.ndarray | None = None) -> np.ndarray:
    """Un-normalised SHOT histograms from neighbours in local coordinates.

    Shapes:
        local: (m, 3) neighbour offsets in the point's LRF; dist: (m,); cosines: (m,)
        ``n_j . z_i``; rows: (m,) point index in ``[0, n_points)``; pair_weights: optional (m,)
        vote of each neighbour (None = 1) -> (n_points, 352) float64.
    """
    azimuth = np.arctan2(local[:, 1], local[:, 0])  # (-pi, pi]
    elevation = np.arcsin(np.clip(local[:, 2] / dist, -1.0, 1.0))  # [-pi/2, pi/2]
    a_bin, a_w = _linear_bins(azimuth / (2 * np.pi) * N_AZIMUTH, N_AZIMUTH, periodic=True)
    e_bin, e_w = _linear_bins((elevation / np.pi + 0.5) * N_ELEVATION, N_ELEVATION, periodic=False)
    r_bin, r_w = _linear_bins(dist / radius * N_RADIAL, N_RADIAL, periodic=False)
    c_bin, c_w = _linear_bins((np.clip(cosines, -1.0, 1.0) + 1.0) * 0.5 * N_COS, N_COS, periodic=False)
    idx = ((a_bin[:, :, None, None, None] * N_ELEVATION + e_bin[:, None, :, None, None]) * N_RADIAL
           + r_bin[:, None, None, :, None]) * N_COS + c_bin[:, None, None, None, :]
    idx = idx + (rows * SHOT_DIM)[:, None, None, None, None]
    w = a_w[:, :, None, None, None] * e_w[:, None, :, None, None] * r_w[:, None, None, :, None] \
        * c_w[:, None, None, None, :]
    if pair_weights is not None:
        w = w * pair_weights[:, None, None, None, None]
    hist = np.bincount(idx.ravel(), weights=w.ravel(), minlength=n_points * SHOT_DIM)
    return hist.reshape(n_points, SHOT_DIM)


@register_descriptor("shot")
def shot(shape: Shape, radius: float | None = None, radius_rel: float | None = None, min_neighbors: int = 5,
         area_weighted: bool = False, chunk_pairs: int = 200_000) -> np.ndarray:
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
    out = np.zeros((n, SHOT_DIM), dtype=np.float32)
    start = 0
    while start < n:
        # the largest block of points [start, stop) with at most chunk_pairs pairs (at least one point)
        stop = int(np.searchsorted(indptr, indptr[start] + chunk_pairs, side="right")) - 1
        stop = min(max(stop, start + 1), n)
        cols = nbr[indptr[start]:indptr[stop]]
        rows = np.repeat(np.arange(stop - start), counts[start:stop])
        offsets = verts[cols] - verts[rows + start]
        dist = np.linalg.norm(offsets, axis=1)
        pw = area[cols] if area is not None else None
        frames = local_reference_frames(offsets, dist, rows, stop - start, r, pw)
        local = np.einsum("mab,mb->ma", frames[rows], offsets)
        cosines = np.einsum("mj,mj->m", normals[cols], frames[rows, 2])
        hist = shot_histograms(local, dist, cosines, rows, stop - start, r, pw)
        norm = np.linalg.norm(hist, axis=1, keepdims=True)
        out[start:stop] = hist / np.where(norm > 0, norm, 1.0)
        start = stop
    out[sparse] = 0.0
    return out
