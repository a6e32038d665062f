"""Farthest-point samples of point sets, keyed on geometry (not on the order of the points).

Used by the rigid ICP (coarse levels and scores, :mod:`kneefm.correspondence.icp`) and by the
functional-map refinement (:mod:`kneefm.correspondence.refine`): a sample that depends on the vertex
order makes the whole registration depend on it.
"""

from __future__ import annotations

import collections
import hashlib

import numpy as np


def farthest_point_indices(P: np.ndarray, n: int) -> np.ndarray:
    """``n`` indices of a farthest-point sample of ``P`` (all of them if ``n >= len(P)``).

    Keyed on geometry only: the first point is the one farthest from the centroid, every next one
    the farthest from those taken, so permuting ``P`` or moving it rigidly selects the same surface
    points. Near-ties (meshes of voxel grids have many exactly equal distances) go to the point of
    smallest coordinate along a generic direction, a position, not an index: each distance is
    scaled by ``1 + 1e-9 · (1 − rank / n)``, ``rank`` that coordinate's rank. Written out in numpy:
    Open3D's farthest-point down-sampling picked 16-158 different points of 1000 on a 4K-vertex
    phantom plate after a mere relabelling of its vertices. Results are memoised per point set
    (the template's sample is drawn once for all subjects).

    Cost: ``n`` passes over ``P`` in a column layout (~12 contiguous length-``len(P)`` ufunc calls
    each, no allocation: ~25 µs per sample on 4K points, ~10× the former ``(n, 3)`` row layout,
    whose length-3 inner loops made each pass ~200-400 µs on these machines).
    """
    P = np.ascontiguousarray(P, dtype=np.float64)
    if n >= len(P):
        return np.arange(len(P))
    key = (hashlib.blake2b(P.tobytes(), digest_size=16).digest(), P.shape, int(n))
    if key not in _FPS_CACHE:
        _FPS_CACHE[key] = _farthest_point_sample(P, int(n))
        while len(_FPS_CACHE) > 64:
            _FPS_CACHE.popitem(last=False)
    return _FPS_CACHE[key].copy()


_FPS_CACHE: "collections.OrderedDict[tuple, np.ndarray]" = collections.OrderedDict()


def _farthest_point_sample(P: np.ndarray, n: int) -> np.ndarray:
    """The sample of :func:`farthest_point_indices`, computed: (n,) int64.

    With ``X = P - mean(P)`` (m, 3) and ``t`` (m,) the tie-break factors: ``picked[0] = argmax_i
    |X_i|² t_i``; then ``nearest_i = min_{l<k} d(i, picked[l])`` and ``picked[k] = argmax_i
    nearest_i t_i``, first index on exact ties. ``d(i, q) = ((x_i-x_q)² + (z_i-z_q)²) + (y_i-y_q)²``
    on the coordinate columns, summed in the order in which numpy's ``einsum("ij,ij->i")`` sums a
    row of 3 on this build, so the sample is bit for bit that of the former row-wise loop (tests
    compare the two; a build summing in another order changes a distance by an ulp, far below the
    1e-9 tie-break, which is what decides between tied points). ``argmax(nearest · t)`` is taken on
    the running product: ``fl(min(a, b) · t) = min(fl(a · t), fl(b · t))`` (rounding is monotone).
    """
    X = P - P.mean(0)
    rank = np.argsort(np.argsort(X @ _TIE_DIRECTION, kind="stable"), kind="stable")
    tie_break = 1.0 + 1e-9 * (1.0 - rank / len(X))
    picked = np.empty(n, dtype=np.int64)
    picked[0] = int(np.argmax(np.einsum("ij,ij->i", X, X) * tie_break))
    x, y, z = (np.ascontiguousarray(X[:, j]) for j in range(3))
    nearest = np.full(len(X), np.inf)
    d, e = np.empty(len(X)), np.empty(len(X))
    for k in range(1, n):
        q = picked[k - 1]
        np.subtract(x, x[q], out=d)
        np.multiply(d, d, out=d)
        np.subtract(z, z[q], out=e)
        np.multiply(e, e, out=e)
        np.add(d, e, out=d)
        np.subtract(y, y[q], out=e)
        np.multiply(e, e, out=e)
        np.add(d, e, out=d)
        np.minimum(nearest, d, out=nearest)
        np.multiply(nearest, tie_break, out=d)
        picked[k] = int(d.argmax())
    return picked


#: a generic direction: the coordinate along it orders tied points by position (translation-invariant
#: after centring; irrational ratios, so no two distinct grid points share it)
_TIE_DIRECTION = np.array([1.0, np.sqrt(2.0), np.pi])
