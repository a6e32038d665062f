"""SHOT against a slow loop-based reference and against its previous vectorised implementation,
and its handling of degenerate supports.

The previous implementation (before the speed-up of kneefm issue 13) is kept below, verbatim but
renamed ``legacy_*``: the current one must give the same descriptors (to 1e-6, in practice to the
bit), including on supports so symmetric that rounding decides the frame (``dome`` below).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial import cKDTree

from kneefm.descriptors import SHOT_DIM, local_reference_frames, shot, shot_histograms
from kneefm.descriptors.neighbourhoods import check_support, radius_neighbours, support_radius
from kneefm.descriptors.shot_descriptor import N_AZIMUTH, N_COS, N_ELEVATION, N_RADIAL, _azimuth_position
from kneefm.errors import KneeFMError
from kneefm.geometry.build import make_shape
from kneefm.geometry.shape import Shape

from tests.helpers.meshes import bumpy_ellipsoid, decimate, random_rotation

def _tent_weights(u: float, n_bins: int, periodic: bool) -> np.ndarray:
    """Linear-interpolation weights of coordinate ``u`` over bins with centres ``b + 0.5``, by tent functions."""
    centres = np.arange(n_bins) + 0.5
    if periodic:
        delta = np.abs(u - centres) % n_bins
        delta = np.minimum(delta, n_bins - delta)
    else:
        delta = np.abs(min(max(u, 0.5), n_bins - 0.5) - centres)
    return np.maximum(0.0, 1.0 - delta)


def reference_shot(verts: np.ndarray, normals: np.ndarray, i: int, radius: float,
                   weights: np.ndarray | None = None) -> np.ndarray:
    """Slow SHOT of vertex ``i``, written from the paper's definitions one neighbour at a time.

    ``weights`` (n,): optional per-vertex weight of every neighbour (the area-weighted variant).
    """
    p = verts[i]
    weights = np.ones(len(verts)) if weights is None else weights
    support = [j for j in range(len(verts)) if j != i and 0 < np.linalg.norm(verts[j] - p) <= radius]
    cov, wsum = np.zeros((3, 3)), 0.0
    for j in support:
        d = verts[j] - p
        w = (radius - np.linalg.norm(d)) * weights[j]
        cov += w * np.outer(d, d)
        wsum += w
    evals, evecs = np.linalg.eigh(cov / wsum)
    axes = {}
    for name, col in (("x", 2), ("z", 0)):
        a = evecs[:, col]
        n_pos = sum(weights[j] for j in support if np.dot(verts[j] - p, a) > 0)
        n_neg = sum(weights[j] for j in support if np.dot(verts[j] - p, a) < 0)
        if n_pos < n_neg or (n_pos == n_neg and sum(np.dot(verts[j] - p, a) for j in support) < 0):
            a = -a
        axes[name] = a
    x, z = axes["x"], axes["z"]
    y = np.cross(z, x)
    hist = np.zeros((8, 2, 2, 11))
    for j in support:
        d = verts[j] - p
        lx, ly, lz = d @ x, d @ y, d @ z
        r = np.linalg.norm(d)
        azimuth = np.arctan2(ly, lx)
        elevation = np.arcsin(lz / r)
        cosine = float(np.clip(normals[j] @ z, -1, 1))
        wa = _tent_weights(azimuth / (2 * np.pi) * 8, 8, periodic=True)
        we = _tent_weights((elevation / np.pi + 0.5) * 2, 2, periodic=False)
        wr = _tent_weights(r / radius * 2, 2, periodic=False)
        wc = _tent_weights((cosine + 1) / 2 * 11, 11, periodic=False)
        hist += weights[j] * np.einsum("a,e,r,c->aerc", wa, we, wr, wc)
    hist = hist.ravel()
    return hist / np.linalg.norm(hist)


@pytest.fixture(scope="module")
def small_shape():
    v, f = bumpy_ellipsoid(3)  # 642 vertices
    return make_shape(v, f, k=5)


def test_matches_loop_reference(small_shape):
    radius = 0.1 * np.sqrt(small_shape.area)
    fast = shot(small_shape, radius=radius)
    assert fast.shape == (small_shape.n_verts, SHOT_DIM) and fast.dtype == np.float32
    for i in np.random.default_rng(0).choice(small_shape.n_verts, 8, replace=False):
        ref = reference_shot(small_shape.verts, small_shape.normals, int(i), radius)
        np.testing.assert_allclose(fast[i], ref, atol=1e-6)


def test_area_weighted_matches_loop_reference(small_shape):
    radius = 0.1 * np.sqrt(small_shape.area)
    fast = shot(small_shape, radius=radius, area_weighted=True)
    weights = small_shape.vertex_areas / small_shape.area * small_shape.n_verts
    for i in np.random.default_rng(1).choice(small_shape.n_verts, 5, replace=False):
        ref = reference_shot(small_shape.verts, small_shape.normals, int(i), radius, weights)
        np.testing.assert_allclose(fast[i], ref, atol=1e-6)


def test_chunking_does_not_change_the_result(small_shape):
    whole = shot(small_shape, radius_rel=0.1)
    chunked = shot(small_shape, radius_rel=0.1, chunk_pairs=1000)
    np.testing.assert_array_equal(whole, chunked)
    np.testing.assert_array_equal(shot(small_shape, radius_rel=0.1, chunk_pairs=1), whole)


def test_rows_are_unit_and_radius_options_agree(small_shape):
    d = shot(small_shape, radius_rel=0.08)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
    same = shot(small_shape, radius=0.08 * np.sqrt(small_shape.area))
    np.testing.assert_array_equal(d, same)
    with pytest.raises(ValueError, match="not both"):
        shot(small_shape, radius=5.0, radius_rel=0.1)


def test_area_weighted_variant_is_close_on_a_uniform_mesh(small_shape):
    plain = shot(small_shape, radius_rel=0.1)
    weighted = shot(small_shape, radius_rel=0.1, area_weighted=True)
    np.testing.assert_allclose(np.linalg.norm(weighted, axis=1), 1.0, atol=1e-5)
    assert np.median(np.sum(plain * weighted, axis=1)) > 0.9


def test_radius_too_small_raises(small_shape):
    with pytest.raises(KneeFMError, match="radius is too small"):
        shot(small_shape, radius=1e-3)


def test_isolated_vertices_warn_once_and_are_zero(small_shape):
    # a far-away spike vertex: its own support is empty, every other vertex is fine
    v = np.vstack([small_shape.verts, [[500.0, 0.0, 0.0], [501.0, 0.0, 0.0], [500.0, 1.0, 0.0]]])
    f = np.vstack([small_shape.faces, [[len(v) - 3, len(v) - 2, len(v) - 1]]])
    shape = make_shape(v, f, k=5, allow_disconnected=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        d = shot(shape, radius_rel=0.1)
    msgs = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(msgs) == 1 and "3 of 645 vertices" in msgs[0]
    assert np.all(d[-3:] == 0) and np.all(np.linalg.norm(d[:-3], axis=1) > 0.99)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        # one point per block: the blocks of the isolated vertices have no pairs at all
        np.testing.assert_array_equal(shot(shape, radius_rel=0.1, chunk_pairs=1), d)


# --- the current implementation against the previous one -----------------------------------------

def _grid(n: int, height) -> tuple[np.ndarray, np.ndarray]:
    """A regular n x n grid of unit spacing, z = height(x, y), split into triangles: verts, faces."""
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float), indexing="ij")
    verts = np.stack([x.ravel(), y.ravel(), height(x, y).ravel()], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return verts, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


@pytest.fixture(scope="module")
def dome():
    """A paraboloid cap sampled on a regular grid: supports are symmetric, so eigenvalues tie and
    the frame is decided by the order in which the covariance sums are added."""
    return make_shape(*_grid(41, lambda x, y: -0.01 * ((x - 20) ** 2 + (y - 20) ** 2)), k=5)


def _tilted_plane(shift: float = 0.0) -> Shape:
    verts, faces = _grid(31, lambda x, y: 0 * x)
    rot = random_rotation(np.random.default_rng(0))
    return make_shape(verts @ rot.T + np.array([3.0, -7.0, 11.0]) + shift, faces, k=5)


@pytest.fixture(scope="module")
def tilted_plane():
    """A regular planar grid in general position: every offset's projection on the normal is 0 up to
    rounding, so the z votes (and with them the whole descriptor) are decided by rounding."""
    return _tilted_plane()


@pytest.fixture(scope="module")
def uneven_shape():
    """A quadric decimation of a bumpy ellipsoid: uneven sampling density."""
    return make_shape(*decimate(*bumpy_ellipsoid(4), 3000), k=5)


def _einsum_sums_like_shot() -> bool:
    """Whether np.einsum("mj,mj->m") adds 3-vectors as (a_x b_x + a_z b_z) + a_y b_y here (numpy's
    AVX2 kernel), the order the fast projections use; ties decided by rounding need the same order."""
    a, b = np.random.default_rng(0).normal(size=(2, 4096, 3))
    return np.array_equal(np.einsum("mj,mj->m", a, b), (a[:, 0] * b[:, 0] + a[:, 2] * b[:, 2]) + a[:, 1] * b[:, 1])


@pytest.mark.parametrize("area_weighted", [False, True])
@pytest.mark.parametrize("radius_rel", [0.06, 0.1])
@pytest.mark.parametrize("mesh", ["small_shape", "bumpy_shape", "uneven_shape"])
def test_matches_previous_implementation(mesh, radius_rel, area_weighted, request):
    shape = request.getfixturevalue(mesh)
    new = shot(shape, radius_rel=radius_rel, area_weighted=area_weighted)
    old = legacy_shot(shape, radius_rel=radius_rel, area_weighted=area_weighted)
    assert new.dtype == old.dtype == np.float32 and new.shape == old.shape
    assert np.abs(new - old).max() <= 1e-6


@pytest.mark.parametrize("area_weighted", [False, True])
@pytest.mark.parametrize("mesh", ["dome", "tilted_plane"])
def test_rounding_decided_frames_as_before(mesh, area_weighted, request):
    if not _einsum_sums_like_shot():
        pytest.skip("np.einsum sums 3-vectors in another order on this CPU; the previous implementation's "
                    "rounding-decided frames differ from the fast one's there")
    shape = request.getfixturevalue(mesh)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # corner vertices of the grid have small supports
        for radius in (3.0, 4.5):
            new = shot(shape, radius=radius, area_weighted=area_weighted)
            old = legacy_shot(shape, radius=radius, area_weighted=area_weighted)
            np.testing.assert_array_equal(new, old)


def test_the_rounding_cases_do_discriminate(dome, monkeypatch):
    """Both meshes above are decided by rounding: on the dome, the previous implementation fed each
    vertex's neighbours in reverse order (sums in another order) gives other descriptors at some
    vertices; on the plane, so does a shift of 1e-7 mm (other rounding of the offsets)."""
    in_order = legacy_radius_neighbours

    def reversed_neighbours(points, radius):
        indptr, cols = in_order(points, radius)
        return indptr, np.concatenate([cols[a:b][::-1] for a, b in zip(indptr[:-1], indptr[1:])])

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        old = legacy_shot(dome, radius=4.5)
        plane, shifted = legacy_shot(_tilted_plane(), radius=4.5), legacy_shot(_tilted_plane(1e-7), radius=4.5)
        monkeypatch.setitem(globals(), "legacy_radius_neighbours", reversed_neighbours)
        reordered = legacy_shot(dome, radius=4.5)
    assert np.sum(np.abs(reordered - old).max(axis=1) > 0.1) >= 2
    assert np.sum(np.abs(shifted - plane).max(axis=1) > 0.1) >= 10


def test_radius_neighbours_match_previous_implementation():
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 10, size=(400, 3))
    for radius in (0.5, 1.5, 4.0):
        new, old = radius_neighbours(pts, radius), legacy_radius_neighbours(pts, radius)
        np.testing.assert_array_equal(new[0], old[0])
        np.testing.assert_array_equal(new[1], old[1])
        assert new[0].dtype == new[1].dtype == np.int64
    # coincident points (a duplicated vertex) are not each other's neighbours, as before
    dup = np.vstack([pts, pts[:5], pts[7:8] + 1e-15])
    for radius in (0.5, 1.5):
        new, old = radius_neighbours(dup, radius), legacy_radius_neighbours(dup, radius)
        np.testing.assert_array_equal(new[0], old[0])
        np.testing.assert_array_equal(new[1], old[1])
    indptr, cols = radius_neighbours(dup, 1.5)
    assert 400 not in cols[indptr[0]:indptr[1]] and 0 not in cols[indptr[400]:indptr[401]]
    # brute force
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    indptr, cols = radius_neighbours(pts, 1.5)
    for i in range(0, 400, 37):
        np.testing.assert_array_equal(cols[indptr[i]:indptr[i + 1]], np.flatnonzero((d[i] > 0) & (d[i] <= 1.5)))


def test_public_helpers_take_pairs_in_any_order(small_shape):
    """local_reference_frames / shot_histograms with shuffled (point, neighbour) pairs, as before."""
    verts, normals = small_shape.verts, small_shape.normals
    radius = 0.1 * np.sqrt(small_shape.area)
    indptr, cols = legacy_radius_neighbours(verts, radius)
    rows = np.repeat(np.arange(len(verts)), np.diff(indptr))
    order = np.random.default_rng(4).permutation(len(rows))
    rows, cols = rows[order], cols[order]
    offsets = verts[cols] - verts[rows]
    dist = np.linalg.norm(offsets, axis=1)
    pw = np.random.default_rng(5).uniform(0.5, 1.5, len(verts))[cols]
    for weights in (None, pw):
        frames = local_reference_frames(offsets, dist, rows, len(verts), radius, weights)
        ref = legacy_local_reference_frames(offsets, dist, rows, len(verts), radius, weights)
        np.testing.assert_allclose(frames, ref, atol=1e-12)
        local = np.einsum("mab,mb->ma", ref[rows], offsets)
        cosines = np.einsum("mj,mj->m", normals[cols], ref[rows, 2])
        hist = shot_histograms(local, dist, cosines, rows, len(verts), radius, weights)
        ref_hist = legacy_shot_histograms(local, dist, cosines, rows, len(verts), radius, weights)
        assert hist.shape == (len(verts), SHOT_DIM)
        np.testing.assert_allclose(hist, ref_hist, atol=1e-12)


def test_azimuth_position_is_atan2_up_to_rounding():
    rng = np.random.default_rng(6)
    x, y = rng.normal(size=(2, 10000))
    x[:50], y[50:100] = 1e-300 * rng.normal(size=50), 0.0   # near the y axis; on the x axis
    y[100:110] = -0.0
    x[110:120] = -x[110:120] * 1e12                         # far left, tiny angle
    ref = np.arctan2(y, x) * N_AZIMUTH / (2 * np.pi) + 4.5
    s = _azimuth_position(x, y)
    assert s.min() >= 0.5 and s.max() <= 8.5
    # equal up to rounding, modulo the period of 8 (-pi and pi are the same direction)
    diff = np.abs(s - ref)
    np.testing.assert_array_less(np.minimum(diff, np.abs(diff - 8.0)), 1e-14)
    x[7] = 0.0                                              # an exact 0 takes np.arctan2
    np.testing.assert_array_equal(_azimuth_position(x, y), np.arctan2(y, x) * (N_AZIMUTH / (2 * np.pi)) + 4.5)


# --- the previous implementation (kneefm before issue 13), the reference of the fast one ----------

def legacy_radius_neighbours(points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """All ordered pairs ``(i, j)``, ``i != j``, with ``0 < ||p_j - p_i|| <= radius``, as CSR arrays.

    Shapes:
        points: (n, 3) -> indptr (n + 1,) int64, indices (m,) int64; the neighbours of point
        ``i`` are ``indices[indptr[i]:indptr[i + 1]]`` (in ascending index order).
    """
    n = points.shape[0]
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray").astype(np.int64)
    if len(pairs):
        d = np.linalg.norm(points[pairs[:, 1]] - points[pairs[:, 0]], axis=1)
        pairs = pairs[d > 1e-12 * radius]
    rows = np.concatenate([pairs[:, 0], pairs[:, 1]])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0]])
    order = np.lexsort((cols, rows))
    rows, cols = rows[order], cols[order]
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
    return indptr, cols


def legacy_local_reference_frames(offsets: np.ndarray, dist: np.ndarray, rows: np.ndarray, n_points: int,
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
    x_axis = _legacy_majority_sign(vecs[:, :, 2], offsets, rows, n_points, pair_weights)
    z_axis = _legacy_majority_sign(vecs[:, :, 0], offsets, rows, n_points, pair_weights)
    y_axis = np.cross(z_axis, x_axis)
    return np.stack([x_axis, y_axis, z_axis], axis=1)


def _legacy_majority_sign(axis: np.ndarray, offsets: np.ndarray, rows: np.ndarray, n_points: int,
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


def _legacy_linear_bins(u: np.ndarray, n_bins: int, periodic: bool) -> tuple[np.ndarray, np.ndarray]:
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


def legacy_shot_histograms(local: np.ndarray, dist: np.ndarray, cosines: np.ndarray, rows: np.ndarray,
                    n_points: int, radius: float, pair_weights: np.ndarray | None = None) -> np.ndarray:
    """Un-normalised SHOT histograms from neighbours in local coordinates.

    Shapes:
        local: (m, 3) neighbour offsets in the point's LRF; dist: (m,); cosines: (m,)
        ``n_j . z_i``; rows: (m,) point index in ``[0, n_points)``; pair_weights: optional (m,)
        vote of each neighbour (None = 1) -> (n_points, 352) float64.
    """
    azimuth = np.arctan2(local[:, 1], local[:, 0])  # (-pi, pi]
    elevation = np.arcsin(np.clip(local[:, 2] / dist, -1.0, 1.0))  # [-pi/2, pi/2]
    a_bin, a_w = _legacy_linear_bins(azimuth / (2 * np.pi) * N_AZIMUTH, N_AZIMUTH, periodic=True)
    e_bin, e_w = _legacy_linear_bins((elevation / np.pi + 0.5) * N_ELEVATION, N_ELEVATION, periodic=False)
    r_bin, r_w = _legacy_linear_bins(dist / radius * N_RADIAL, N_RADIAL, periodic=False)
    c_bin, c_w = _legacy_linear_bins((np.clip(cosines, -1.0, 1.0) + 1.0) * 0.5 * N_COS, N_COS, periodic=False)
    idx = ((a_bin[:, :, None, None, None] * N_ELEVATION + e_bin[:, None, :, None, None]) * N_RADIAL
           + r_bin[:, None, None, :, None]) * N_COS + c_bin[:, None, None, None, :]
    idx = idx + (rows * SHOT_DIM)[:, None, None, None, None]
    w = a_w[:, :, None, None, None] * e_w[:, None, :, None, None] * r_w[:, None, None, :, None] \
        * c_w[:, None, None, None, :]
    if pair_weights is not None:
        w = w * pair_weights[:, None, None, None, None]
    hist = np.bincount(idx.ravel(), weights=w.ravel(), minlength=n_points * SHOT_DIM)
    return hist.reshape(n_points, SHOT_DIM)


def legacy_shot(shape: Shape, radius: float | None = None, radius_rel: float | None = None, min_neighbors: int = 5,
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
    indptr, nbr = legacy_radius_neighbours(verts, r)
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
        frames = legacy_local_reference_frames(offsets, dist, rows, stop - start, r, pw)
        local = np.einsum("mab,mb->ma", frames[rows], offsets)
        cosines = np.einsum("mj,mj->m", normals[cols], frames[rows, 2])
        hist = legacy_shot_histograms(local, dist, cosines, rows, stop - start, r, pw)
        norm = np.linalg.norm(hist, axis=1, keepdims=True)
        out[start:stop] = hist / np.where(norm > 0, norm, 1.0)
        start = stop
    out[sparse] = 0.0
    return out
