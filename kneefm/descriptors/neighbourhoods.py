"""Euclidean radius neighbourhoods of mesh vertices, and the support radius of local descriptors.

The vertices of a shape are both the feature points and the support points of the local
descriptors (SHOT, FPFH): the support of vertex ``i`` is every *other* vertex ``j`` with
``0 < ||v_j - v_i|| <= R``. Coincident vertices (distance 0) carry no direction and are left out.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial import cKDTree

from kneefm.errors import KneeFMError
from kneefm.geometry.shape import Shape

#: default support radius as a fraction of sqrt(surface area) (SHOT's authors: 5–10 %). 10 %, not 6 %:
#: SHOT's local reference frame flips its x axis on smooth patches when the support is small, so
#: at 6 % two decimations of one surface give SHOT correlations of only ~0.30 at corresponding
#: vertices, against ~0.78 at 10 % (tests/descriptors); on the knee phantom's femoral cartilage
#: the Procrustes map error drops from 8.5 to 4.5 mm (fm_procrustes, 8 pairs; docs/architecture.md).
DEFAULT_RADIUS_REL = 0.10


def support_radius(shape: Shape, radius: float | None = None, radius_rel: float | None = None) -> float:
    """The support radius ``R`` in mm: ``radius`` if given, else ``radius_rel * sqrt(area)``.

    ``radius_rel`` defaults to :data:`DEFAULT_RADIUS_REL`. Giving both is an error.
    """
    if radius is not None and radius_rel is not None:
        raise KneeFMError(f"give either radius (mm) or radius_rel (fraction of sqrt(area)), not both: "
                         f"radius={radius}, radius_rel={radius_rel}")
    if radius is not None:
        r = float(radius)
    else:
        rel = DEFAULT_RADIUS_REL if radius_rel is None else float(radius_rel)
        if not np.isfinite(rel) or rel <= 0:
            raise KneeFMError(f"radius_rel must be a positive number, got {radius_rel}")
        r = rel * np.sqrt(shape.area)
    if not np.isfinite(r) or r <= 0:
        raise KneeFMError(f"the support radius must be a positive number of mm, got {r} "
                         f"(radius={radius}, radius_rel={radius_rel}, area={shape.area})")
    return r


def radius_neighbours(points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """All ordered pairs ``(i, j)``, ``i != j``, with ``0 < ||p_j - p_i|| <= radius``, as CSR arrays.

    Shapes:
        points: (n, 3) -> indptr (n + 1,) int64, indices (m,) int64; the neighbours of point
        ``i`` are ``indices[indptr[i]:indptr[i + 1]]`` (in ascending index order).

    The unordered pairs come from ``cKDTree.query_pairs``; both directions are ordered by one sort
    of the key ``i * n + j``. Coincident points (``||p_j - p_i|| <= 1e-12 radius``) are looked for
    with a second query at twice that radius, and only when it finds some are all distances computed.
    """
    n = points.shape[0]
    tree = cKDTree(points)
    pairs = tree.query_pairs(radius, output_type="ndarray").astype(np.int64, copy=False)
    if len(pairs) and len(tree.query_pairs(2e-12 * radius, output_type="ndarray")):
        d = np.linalg.norm(points[pairs[:, 1]] - points[pairs[:, 0]], axis=1)
        pairs = pairs[d > 1e-12 * radius]
    key_dtype = np.int32 if n * n <= np.iinfo(np.int32).max else np.int64
    i, j = pairs[:, 0].astype(key_dtype), pairs[:, 1].astype(key_dtype)
    key = np.concatenate([i * key_dtype(n) + j, j * key_dtype(n) + i])  # row * n + col
    key.sort()
    counts = np.bincount(pairs.ravel(), minlength=n)
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    cols = key.astype(np.int64) - np.repeat(np.arange(n, dtype=np.int64) * n, counts)
    return indptr, cols


def check_support(counts: np.ndarray, min_neighbors: int, radius: float, descriptor: str,
                  shape: Shape) -> np.ndarray:
    """Flag vertices whose support has fewer than ``min_neighbors`` points.

    Warns once (with the count) when some are flagged; raises :class:`KneeFMError` when more than
    half of the vertices are, since then the radius is too small for the mesh's resolution.

    Shapes:
        counts: (n,) neighbours per vertex -> (n,) bool, True where the support is too small.
    """
    sparse = counts < min_neighbors
    n_sparse = int(sparse.sum())
    if n_sparse == 0:
        return sparse
    median_edge = _median_edge_length(shape)
    if n_sparse > 0.5 * len(counts):
        raise KneeFMError(
            f"{descriptor}: {n_sparse} of {len(counts)} vertices have fewer than {min_neighbors} neighbours "
            f"within the support radius {radius:.4g} mm; the radius is too small for this mesh's resolution "
            f"(median edge length {median_edge:.4g} mm); use a larger radius / radius_rel",
            subject=shape.subject_id or None, structure=shape.structure or None)
    warnings.warn(
        f"{descriptor}: {n_sparse} of {len(counts)} vertices have fewer than {min_neighbors} neighbours within "
        f"the support radius {radius:.4g} mm (median edge length {median_edge:.4g} mm); their descriptor "
        "is set to zero", RuntimeWarning, stacklevel=3)
    return sparse


def _median_edge_length(shape: Shape) -> float:
    f = shape.faces
    if len(f) == 0:
        return float("nan")
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return float(np.median(np.linalg.norm(shape.verts[e[:, 0]] - shape.verts[e[:, 1]], axis=1)))
