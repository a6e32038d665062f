"""Does a triangle mesh intersect itself? Open3D's answer, without its all-pairs loop.

Open3D's ``TriangleMesh.is_self_intersecting`` tests every pair of triangles that share no
vertex index: the pair intersects when the closed axis-aligned bounding boxes (AABBs) overlap
(Open3D 0.20 checks the boxes first: two parallel triangles 1e-21 apart, which Möller's epsilon
alone would call coplanar and overlapping, are not reported) and Möller's test (``NoDivTriTriIsect``, 1997, run on the six vertices centred on their mean and
divided per axis by their standard deviation + 1e-12, with signed plane distances below
``1e-6`` snapped to 0) says so. That is ``f (f - 1) / 2`` pairs: about 0.4 s of one core for
8000 faces, and :func:`kneefm.geometry.meshing.mesh_quality` paid it twice (``is_watertight``
repeats it).

:func:`self_intersecting` gives the same answer in about 0.05 s for 8000 faces:

1. **broad phase** (:func:`aabb_overlap_pairs`): the pairs whose closed AABBs overlap, from a
   uniform grid of cells (each triangle is listed in every cell its AABB touches; two
   triangles whose boxes overlap share a cell), then the exact box test; pairs that share a
   vertex index are dropped, as Open3D drops them;
2. **narrow phase, vectorised** (:func:`classify_pairs`): Möller's test with Open3D's
   normalisation and epsilon, in numpy over all candidate pairs. A pair is decided here only
   when the decision holds with a wide margin against round-off (plane distances at least
   ``1e-10`` away from the epsilon, interval gaps, or for pairs Möller treats as coplanar the
   gap along one of the six in-plane edge normals, at least ``1e-6`` of their magnitude);
   every other pair is *undecided*;
3. **exact confirmation**: the pairs decided as intersecting and the undecided ones are handed,
   one at a time, to Open3D itself (a two-triangle mesh of the same six vertices in the same
   order: the same arithmetic as inside the full mesh), stopping at the first that intersects.

So the result equals Open3D's whenever the margins of step 2 hold, and they are far wider than
the round-off of the test (about ``1e-13`` in these normalised units).
"""

from __future__ import annotations

import numpy as np

# Open3D 0.18-0.20: 3rdparty/tomasakeninemoeller/opttritri.h (USE_EPSILON_TEST, EPSILON)
MOLLER_EPSILON = 1e-6
_DIST_MARGIN = 1e-10   # plane distances this close to MOLLER_EPSILON are left to Open3D
_GAP_MARGIN = 1e-6     # relative interval gaps smaller than this are left to Open3D

FALSE, TRUE, UNDECIDED = 0, 1, 2


def aabb_overlap_pairs(verts: np.ndarray, faces: np.ndarray, max_entries_per_face: int = 64
                       ) -> tuple[np.ndarray, np.ndarray]:
    """All pairs ``a < b`` of triangles whose closed bounding boxes overlap.

    Boxes ``[lo, hi]`` overlap when ``lo_a <= hi_b`` and ``lo_b <= hi_a`` on every axis (the
    test of Open3D's ``IntersectionTest::AABBAABB``). Candidates come from a grid of cubic
    cells (edge: the median box extent, doubled until the triangles are listed in at most
    ``max_entries_per_face`` cells on average), so the work is about linear in ``f`` for a
    surface mesh.

    Shapes: verts (n, 3), faces (f, 3) -> a (p,), b (p,) int64 face indices, ``a < b``, each
    pair once, sorted by ``a * f + b``.
    """
    faces = np.asarray(faces, dtype=np.int64)
    f = len(faces)
    if f < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    tri = np.asarray(verts, dtype=np.float64)[faces]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    origin = lo.min(axis=0)
    extent = float(np.median((hi - lo).max(axis=1)))
    cell = extent if extent > 0 else max(float((hi.max(axis=0) - origin).max()), 1.0)
    while True:
        c_lo = np.floor((lo - origin) / cell).astype(np.int64)
        c_hi = np.floor((hi - origin) / cell).astype(np.int64)
        span = c_hi - c_lo + 1
        n_cells = span.prod(axis=1)
        if n_cells.sum() <= max_entries_per_face * f:
            break
        cell *= 2.0
    # one entry per (face, cell its box touches), sorted by cell
    face_of = np.repeat(np.arange(f), n_cells)
    local = np.arange(int(n_cells.sum())) - np.repeat(np.cumsum(n_cells) - n_cells, n_cells)
    sy, sz = span[face_of, 1], span[face_of, 2]
    cell_xyz = c_lo[face_of] + np.stack([local // (sy * sz), (local // sz) % sy, local % sz], axis=1)
    dims = c_hi.max(axis=0) + 1
    order = np.argsort((cell_xyz[:, 0] * dims[1] + cell_xyz[:, 1]) * dims[2] + cell_xyz[:, 2])
    face_of, cell_xyz = face_of[order], cell_xyz[order]
    # all pairs of entries within one cell
    new_cell = np.r_[True, np.any(cell_xyz[1:] != cell_xyz[:-1], axis=1)]
    starts = np.flatnonzero(new_cell)
    group_end = np.repeat(np.r_[starts[1:], len(face_of)], np.diff(np.r_[starts, len(face_of)]))
    count = group_end - np.arange(len(face_of)) - 1
    first = np.repeat(np.arange(len(face_of)), count)
    second = first + 1 + np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
    a, b = face_of[first], face_of[second]
    # closed box overlap, one axis at a time (1-D gathers are the cost here)
    for axis in range(3):
        lo_ax, hi_ax = np.ascontiguousarray(lo[:, axis]), np.ascontiguousarray(hi[:, axis])
        ok = (lo_ax[a] <= hi_ax[b]) & (lo_ax[b] <= hi_ax[a])
        a, b, first = a[ok], b[ok], first[ok]
    # each overlapping pair is kept in one cell only: the one holding the low corner of the
    # intersection of the two boxes (so no de-duplication is needed)
    for axis in range(3):
        c_ax, own = np.ascontiguousarray(c_lo[:, axis]), np.ascontiguousarray(cell_xyz[:, axis])
        keep = own[first] == np.maximum(c_ax[a], c_ax[b])
        a, b, first = a[keep], b[keep], first[keep]
    a, b = np.minimum(a, b), np.maximum(a, b)
    order = np.argsort(a * f + b)
    return a[order], b[order]


def _plane_distances(T: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Möller's signed distances ``N . U_i + d`` of the vertices of ``U`` to the plane of ``T``.

    ``N = (T1 - T0) x (T2 - T0)``, ``d = -N . T0``; shapes (m, 3, 3), (m, 3, 3) -> distances
    (m, 3) and ``N`` (m, 3)."""
    N = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    d = -np.einsum("mj,mj->m", N, T[:, 0])
    return np.einsum("mj,mij->mi", N, U) + d[:, None], N


def _interval(vp: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, ...]:
    """Möller's NEWCOMPUTE_INTERVALS for non-coplanar pairs: ``A, B, C, X0, X1`` of each pair.

    The lone vertex ``k`` (alone on its side of the other plane) and the two others ``i, j``:
    ``A = vp_k``, ``B = (vp_i - vp_k) D_k``, ``C = (vp_j - vp_k) D_k``, ``X0 = D_k - D_i``,
    ``X1 = D_k - D_j``; the branch order of the C macro picks ``k``. Shapes (m, 3) -> (m,) each.
    """
    d0, d1, d2 = dist.T
    k = np.select([d0 * d1 > 0, d0 * d2 > 0, (d1 * d2 > 0) | (d0 != 0), d1 != 0], [2, 1, 0, 1], default=2)
    others = np.array([[1, 2], [0, 2], [0, 1]])[k]
    rows = np.arange(len(k))
    i, j = others[:, 0], others[:, 1]
    vk, dk = vp[rows, k], dist[rows, k]
    return vk, (vp[rows, i] - vk) * dk, (vp[rows, j] - vk) * dk, dk - dist[rows, i], dk - dist[rows, j]


def _separated_in_plane(V: np.ndarray, U: np.ndarray, N: np.ndarray) -> np.ndarray:
    """For pairs Möller treats as coplanar: whether the triangles are apart in its 2-D projection.

    The projection drops the axis of the largest ``|N|`` component (ties as in
    ``coplanar_tri_tri``); two triangles in a plane are disjoint iff one of the six edge normals
    separates them (separating axis theorem). A pair counts as apart only if that gap exceeds
    ``_GAP_MARGIN`` of the coordinates' magnitude; Open3D's edge-edge and point-in-triangle tests
    then return 0 as well. Shapes: V, U (m, 3, 3), N (m, 3) -> (m,) bool.
    """
    A = np.abs(N)
    drop = np.where(A[:, 0] > A[:, 1], np.where(A[:, 0] > A[:, 2], 0, 2), np.where(A[:, 2] > A[:, 1], 2, 1))
    keep = np.array([[1, 2], [0, 2], [0, 1]])[drop][:, None, :]  # the two axes kept, (m, 1, 2)
    v2, u2 = np.take_along_axis(V, keep, axis=2), np.take_along_axis(U, keep, axis=2)
    apart = np.zeros(len(N), dtype=bool)
    size = np.maximum(np.abs(v2).max(axis=(1, 2)), np.abs(u2).max(axis=(1, 2)))
    for tri in (v2, u2):
        for i in range(3):
            edge = tri[:, (i + 1) % 3] - tri[:, i]
            normal = np.stack([-edge[:, 1], edge[:, 0]], axis=1)
            pv = np.einsum("mj,mij->mi", normal, v2)
            pu = np.einsum("mj,mij->mi", normal, u2)
            gap = np.maximum(pu.min(axis=1) - pv.max(axis=1), pv.min(axis=1) - pu.max(axis=1))
            apart |= gap > _GAP_MARGIN * np.abs(normal).sum(axis=1) * size
    return apart


def classify_pairs(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Möller's triangle-triangle test as Open3D runs it, vectorised, with round-off margins.

    ``P[m]`` and ``Q[m]`` are the two triangles of pair ``m`` (world coordinates, vertices in
    mesh order). Returns per pair ``FALSE`` (no intersection, with margin), ``TRUE``
    (intersection, with margin) or ``UNDECIDED`` (a plane distance within ``_DIST_MARGIN`` of
    the epsilon, an interval gap within ``_GAP_MARGIN`` of 0, or coplanar after snapping and
    not apart with margin in the plane, :func:`_separated_in_plane`).

    Shapes: P, Q (m, 3, 3) -> (m,) int8.
    """
    six = np.concatenate([P, Q], axis=1)
    mu = (six[:, 0] + six[:, 1] + six[:, 2] + six[:, 3] + six[:, 4] + six[:, 5]) / 6
    sigma = np.sqrt(((six - mu[:, None]) ** 2).sum(axis=1) / 5) + 1e-12
    V = (P - mu[:, None]) / sigma[:, None]
    U = (Q - mu[:, None]) / sigma[:, None]
    result = np.full(len(P), FALSE, dtype=np.int8)

    du, N1 = _plane_distances(V, U)
    dv, N2 = _plane_distances(U, V)
    # a distance this close to the epsilon may be snapped differently by Open3D's round-off
    ambiguous_u = (np.abs(np.abs(du) - MOLLER_EPSILON) <= _DIST_MARGIN).any(axis=1)
    ambiguous_v = (np.abs(np.abs(dv) - MOLLER_EPSILON) <= _DIST_MARGIN).any(axis=1)
    du = np.where(np.abs(du) < MOLLER_EPSILON, 0.0, du)
    dv = np.where(np.abs(dv) < MOLLER_EPSILON, 0.0, dv)
    one_side_u = (du[:, 0] * du[:, 1] > 0) & (du[:, 0] * du[:, 2] > 0)  # Q strictly on one side of P
    one_side_v = (dv[:, 0] * dv[:, 1] > 0) & (dv[:, 0] * dv[:, 2] > 0)
    apart = (one_side_u & ~ambiguous_u) | (one_side_v & ~ambiguous_v)   # Möller returns 0, surely
    coplanar = np.all(dv == 0, axis=1) | np.all(du == 0, axis=1)
    unsure = ~apart & (ambiguous_u | ambiguous_v)
    result[unsure] = UNDECIDED
    flat = np.flatnonzero(~apart & ~unsure & coplanar)
    result[flat] = np.where(_separated_in_plane(V[flat], U[flat], N1[flat]), FALSE, UNDECIDED)
    todo = np.flatnonzero(~apart & ~unsure & ~coplanar)
    if len(todo) == 0:
        return result
    V, U, du, dv, N1, N2 = V[todo], U[todo], du[todo], dv[todo], N1[todo], N2[todo]
    index = np.argmax(np.abs(np.cross(N1, N2)), axis=1)  # first maximum, as the C code
    rows = np.arange(len(todo))
    a, b, c, x0, x1 = _interval(V[rows, :, index], dv)
    d, e, f, y0, y1 = _interval(U[rows, :, index], du)
    xx, yy = x0 * x1, y0 * y1
    xxyy = xx * yy
    t1, t2 = a * xxyy, d * xxyy
    i1 = np.sort(np.stack([t1 + b * x1 * yy, t1 + c * x0 * yy], axis=1), axis=1)
    i2 = np.sort(np.stack([t2 + e * xx * y1, t2 + f * xx * y0], axis=1), axis=1)
    gap = np.maximum(i2[:, 0] - i1[:, 1], i1[:, 0] - i2[:, 1])  # > 0: separated intervals
    scale = np.abs(t1) + np.abs(b * x1 * yy) + np.abs(c * x0 * yy) + np.abs(t2) + np.abs(e * xx * y1) \
        + np.abs(f * xx * y0)
    margin = _GAP_MARGIN * scale
    result[todo] = np.where(gap > margin, FALSE, np.where(gap < -margin, TRUE, UNDECIDED))
    return result


def _open3d_pair_intersects(P: np.ndarray, Q: np.ndarray) -> bool:
    """Open3D's own verdict on one pair: a mesh of the two triangles' six vertices (same order)."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.concatenate([P, Q]).astype(np.float64)),
                                     o3d.utility.Vector3iVector(np.array([[0, 1, 2], [3, 4, 5]], np.int32)))
    return bool(mesh.is_self_intersecting())


def self_intersecting(verts: np.ndarray, faces: np.ndarray) -> bool:
    """Whether two triangles that share no vertex index intersect: Open3D's
    ``is_self_intersecting`` (module docstring), in about linear time.

    Shapes: verts (n, 3), faces (f, 3) -> bool.
    """
    verts = np.asarray(verts, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    a, b = aabb_overlap_pairs(verts, faces)
    fa, fb = faces[a], faces[b]
    apart = ~(fa[:, :, None] == fb[:, None, :]).any(axis=(1, 2))
    a, b = a[apart], b[apart]
    if len(a) == 0:
        return False
    verdict = classify_pairs(verts[faces[a]], verts[faces[b]])
    # likely intersections first: the first confirmed one decides
    for m in np.concatenate([np.flatnonzero(verdict == TRUE), np.flatnonzero(verdict == UNDECIDED)]):
        if _open3d_pair_intersects(verts[faces[a[m]]], verts[faces[b[m]]]):
            return True
    return False
