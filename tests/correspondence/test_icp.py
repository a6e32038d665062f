import numpy as np
import pytest

from kneefm.correspondence.icp import icp_pointmap, rigid_icp, rotation_angle_deg, start_candidates
from kneefm.errors import KneeFMError
from tests.helpers.meshes import make, rotation


@pytest.mark.parametrize("angle,method", [(20.0, "point_to_plane"), (90.0, "point_to_plane"),
                                          (90.0, "point_to_point"), (160.0, "point_to_plane")])
def test_icp_recovers_rigid_motion(bumpy, angle, method):
    T, v, f = bumpy
    R, t = rotation([0.3, -1.0, 0.6], angle), np.array([25.0, -4.0, 12.0])
    S = make(v @ R.T + t, f)
    # beyond the knee-MRI orientation prior (60°) the prior must be switched off
    t2s, res = icp_pointmap(T, S, method=method, max_rotation_deg=None if angle > 60 else 60.0)
    assert np.abs(res.transform[:3, :3] - R).max() < 1e-3
    assert np.abs(res.transform[:3, 3] - t).max() < 1e-3
    assert np.array_equal(t2s, np.arange(T.n_verts))


def test_start_candidates_are_proper_rotations(bumpy):
    P = bumpy[1]
    cands = start_candidates(P, P @ rotation([1, 0, 0], 40).T)
    assert len(cands) == 5
    assert np.allclose(cands[0][:3, :3], np.eye(3))
    for T in cands:
        assert np.isclose(np.linalg.det(T[:3, :3]), 1.0)
        assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3))


def test_icp_bad_input(bumpy):
    P = bumpy[1]
    with pytest.raises(KneeFMError, match="normals"):       # point-to-point (the default) needs none
        rigid_icp(P, P, method="point_to_plane")
    with pytest.raises(KneeFMError, match="NaN"):
        rigid_icp(np.r_[P, [[np.nan, 0, 0]]], P, method="point_to_point")
    with pytest.raises(KneeFMError, match="unknown ICP method"):
        rigid_icp(P, P, method="affine")


def test_rotation_angle_of_known_rotations():
    for angle in (0.0, 10.0, 90.0, 179.0):
        T = np.eye(4)
        T[:3, :3] = rotation([0.2, 0.5, -1.0], angle)
        assert rotation_angle_deg(T) == pytest.approx(angle, abs=1e-6)


def test_orientation_prior_rules_out_flips_of_a_symmetric_shape():
    """An exactly symmetric ellipsoid fits equally well flipped by 180°; the prior keeps the small rotation."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=30)
    v = np.asarray(mesh.vertices) * np.array([30.0, 18.0, 3.0])  # a thin plate, like a tibial cartilage
    f = np.asarray(mesh.triangles)
    T_shape = make(v, f)
    R = rotation([0.0, 0.0, 1.0], 8.0)
    S = make(v @ R.T + np.array([2.0, -3.0, 1.0]), f)
    res = rigid_icp(T_shape.verts, S.verts, S.normals, max_rotation_deg=60.0)
    assert rotation_angle_deg(res.transform) < 20.0
    assert np.abs(res.transform[:3, :3] - R).max() < 1e-2


# ---------------------------------------------------------------------------- never worse than plain
def plain_icp(src, dst):
    """The reference of the issue: Open3D point-to-point ICP from aligned centroids, 10 then 3 mm."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
    b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(dst))
    T = np.eye(4)
    T[:3, 3] = dst.mean(0) - src.mean(0)
    for d in (10.0, 3.0):
        T = np.asarray(reg.registration_icp(a, b, d, T, reg.TransformationEstimationPointToPoint()).transformation)
    return T


def moved(T, P):
    return P @ T[:3, :3].T + T[:3, 3]


def symmetric_rms(T, src, dst):
    """sqrt of the mean of both mean squared closest-point distances, every point (mm)."""
    from scipy.spatial import cKDTree

    fwd = cKDTree(dst).query(moved(T, src))[0]
    bwd = cKDTree(src).query(moved(np.linalg.inv(T), dst))[0]
    return float(np.sqrt(0.5 * (np.mean(fwd ** 2) + np.mean(bwd ** 2))))


def _plate(rng, radii=(20.0, 14.0, 1.5), resolution=40, bump=0.0):
    """A near-symmetric thin elliptic plate (a tibial cartilage is close to one)."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=resolution)
    u = np.asarray(m.vertices)
    r = 1.0 + bump * np.exp(-np.sum((u - np.array([0.5, 0.3, 0.0])) ** 2, axis=1) / 0.2)
    return u * r[:, None] * np.asarray(radii), np.asarray(m.triangles)


def _pair(kind: str):
    """(source points, target points): a template and a *different* subject, as on real knees."""
    from tests.helpers.meshes import bumpy_surface, decimate

    rng = np.random.default_rng(3)
    if kind == "deformed":              # smooth non-isometric deformation, other decimation, 15° + 8 mm
        v, f = bumpy_surface(resolution=45, seed=1)
        src = decimate(v, f, 3000)[0]
        dst = decimate(v, f, 2400)[0]
        dst = dst * (1.0 + 0.08 * np.c_[np.sin(dst[:, 1] / 15.0), np.cos(dst[:, 2] / 12.0), np.sin(dst[:, 0] / 20.0)])
        return src, moved(_motion([1.0, 2.0, 0.5], 15.0, [8.0, -3.0, 2.0]), dst)
    if kind == "plate":                 # near-symmetric plate, the subject a little larger and bumped, 12° in plane
        src = _plate(rng)[0]
        dst = _plate(rng, radii=(21.0, 13.5, 1.7), bump=0.15)[0]
        return src, moved(_motion([0.1, 0.2, 1.0], 12.0, [3.0, -2.0, 1.0]), dst)
    if kind == "cut":                   # the subject cut by the field of view (a femur shaft)
        v, f = bumpy_surface(resolution=40, seed=2, radii=(16.0, 18.0, 35.0))
        dst = v[v[:, 2] < 20.0]
        return v, moved(_motion([1.0, 0.0, 0.3], 10.0, [2.0, 2.0, -4.0]), dst * 1.03)
    raise ValueError(kind)


def _motion(axis, angle, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rotation(axis, angle), t
    return T


@pytest.mark.parametrize("kind", ["deformed", "plate", "cut"])
def test_icp_is_never_worse_than_the_plain_icp(kind):
    """The issue's reference (plain point-to-point from centroids) is start 0 of rigid_icp, so the
    result can only be better by the symmetric score; on the plate it must also not flip."""
    src, dst = _pair(kind)
    res = rigid_icp(src, dst)
    plain = symmetric_rms(plain_icp(src, dst), src, dst)
    assert symmetric_rms(res.transform, src, dst) <= plain * 1.001 + 1e-6
    assert rotation_angle_deg(res.transform) < 30.0


# ---------------------------------------------------------------------------- invariance
def _moved_permuted(dst, seed):
    """``dst`` moved by a random rigid motion (5-15°, <= 10 mm per axis) and relabelled: (M, dst')."""
    rng = np.random.default_rng(seed)
    M = _motion(rng.normal(size=3), rng.uniform(5.0, 15.0), rng.uniform(-10.0, 10.0, 3))
    out = np.empty_like(dst)
    out[rng.permutation(len(dst))] = moved(M, dst)
    return M, out


@pytest.mark.parametrize("kind,seed,max_iter", [("deformed", 0, 30), ("deformed", 1, 30), ("cut", 3, 100),
                                                ("cut", 5, 100)])
def test_icp_moves_with_a_rigidly_moved_and_permuted_target(kind, seed, max_iter):
    """Move the target rigidly and relabel its vertices: the registered source moves with it
    (<= 0.05 mm). Sample and score are keyed on geometry; what is left is the identity start (the
    orientation prior), which the ICP forgets once it converges: at the default 30 steps (those of
    the plain ICP) the cut shaft still slides (0.5-0.9 mm), with 100 it has settled. (A near-symmetric
    plate can settle in a different in-plane basin from a start 10° away: no test there.)"""
    src, dst = _pair(kind)
    M, dst2 = _moved_permuted(dst, seed)
    a = moved(rigid_icp(src, dst, max_iter=max_iter).transform, src)
    b = moved(rigid_icp(src, dst2, max_iter=max_iter).transform, src)
    assert np.abs(moved(np.linalg.inv(M), b) - a).max() <= 0.05


@pytest.mark.parametrize("kind", ["deformed", "plate", "cut"])
def test_icp_does_not_depend_on_the_vertex_order(kind):
    """Relabelling source and target vertices gives the same registered source (up to rounding):
    the subsample is a farthest-point sample keyed on geometry, not a random index draw."""
    src, dst = _pair(kind)
    rng = np.random.default_rng(0)
    ps, pd = rng.permutation(len(src)), rng.permutation(len(dst))
    a = moved(rigid_icp(src, dst).transform, src)
    b = moved(rigid_icp(src[ps], dst[pd]).transform, src)
    assert np.abs(b - a).max() < 1e-9


def test_farthest_point_sample_is_keyed_on_geometry():
    from kneefm.correspondence.icp import farthest_point_indices

    src = _pair("cut")[1]
    M, _ = _moved_permuted(src, 0)
    perm = np.random.default_rng(1).permutation(len(src))
    P = np.empty_like(src)
    P[perm] = moved(M, src)                       # P[perm[i]] = moved src[i]
    idx = farthest_point_indices(src, 300)
    assert len(set(idx)) == 300
    assert set(perm[idx]) == set(farthest_point_indices(P, 300))
    assert np.array_equal(farthest_point_indices(src, 10 ** 6), np.arange(len(src)))


def test_farthest_point_sample_is_keyed_on_geometry_even_with_exact_ties():
    """A lattice (every distance ties with many others, like meshes of voxel grids): the sample of a
    relabelled, translated copy is the same set of points."""
    from kneefm.correspondence.icp import farthest_point_indices

    g = np.arange(12, dtype=float)
    P = np.stack(np.meshgrid(g, g, g[:4], indexing="ij"), -1).reshape(-1, 3) * 0.7
    perm = np.random.default_rng(0).permutation(len(P))
    Q = np.empty_like(P)
    Q[perm] = P + np.array([31.0, -7.5, 2.25])
    a, b = farthest_point_indices(P, 100), farthest_point_indices(Q, 100)
    assert np.array_equal(perm[a], b)                      # the same points, in the same order
    d = np.min(np.linalg.norm(P[a][:, None] - P[a][None], axis=-1) + 1e9 * np.eye(100), axis=1)
    assert d.min() > 0.75                                  # and spread out (spacing 0.7: no two adjacent)


# ---------------------------------------------------------------------------- farthest-point sampling speed-up
def _row_wise_farthest_point_sample(P, n):
    """The former row-wise loop (``(m, 3)`` einsum per sample), the oracle of the column-layout one."""
    from kneefm.geometry.sampling import _TIE_DIRECTION

    X = P - P.mean(0)
    rank = np.argsort(np.argsort(X @ _TIE_DIRECTION, kind="stable"), kind="stable")
    tie_break = 1.0 + 1e-9 * (1.0 - rank / len(X))
    picked = np.empty(n, dtype=np.int64)
    picked[0] = int(np.argmax(np.einsum("ij,ij->i", X, X) * tie_break))
    nearest = np.full(len(X), np.inf)
    for k in range(1, n):
        diff = X - X[picked[k - 1]]
        np.minimum(nearest, np.einsum("ij,ij->i", diff, diff), out=nearest)
        picked[k] = int(np.argmax(nearest * tie_break))
    return picked


def _clouds():
    from tests.helpers.meshes import bumpy_surface

    rng = np.random.default_rng(5)
    g = np.arange(10, dtype=float)
    lattice = np.stack(np.meshgrid(g, g, g[:5], indexing="ij"), -1).reshape(-1, 3) * 0.7
    yield "surface", bumpy_surface(resolution=60, seed=4)[0] * 3.0
    yield "lattice", lattice + np.array([12.5, -3.0, 40.0])           # exact ties everywhere
    yield "gaussian", rng.normal(size=(2000, 3)) * np.array([30.0, 5.0, 1.0]) + 100.0
    yield "cut", _pair("cut")[1]


@pytest.mark.parametrize("name,P", list(_clouds()), ids=[c[0] for c in _clouds()])
def test_farthest_point_sample_equals_the_former_row_wise_loop(name, P):
    """Bit for bit the same indices as before the column-layout rewrite (ties included)."""
    from kneefm.geometry.sampling import _farthest_point_sample

    n = min(300, len(P) - 1)
    assert np.array_equal(_farthest_point_sample(P, n), _row_wise_farthest_point_sample(P, n))


def test_farthest_point_sample_is_the_greedy_max_min_sample():
    """Brute force: each pick is (one of) the points farthest from the ones taken before it, the first
    the point farthest from the centroid; distances from scipy's cdist, independent of the code."""
    from scipy.spatial.distance import cdist

    from kneefm.geometry.sampling import farthest_point_indices

    P = np.random.default_rng(2).normal(size=(1500, 3)) * np.array([20.0, 8.0, 3.0])
    idx = farthest_point_indices(P, 120)
    r = np.linalg.norm(P - P.mean(0), axis=1)
    assert r[idx[0]] >= r.max() * (1 - 1e-8)
    D = cdist(P, P[idx])
    for k in range(1, len(idx)):
        gap = D[:, :k].min(axis=1)
        assert gap[idx[k]] >= gap.max() * (1 - 1e-8)


@pytest.mark.parametrize("kind", ["deformed", "plate", "cut"])
def test_icp_speed_ups_keep_the_former_result(kind, monkeypatch):
    """The former path (row-wise farthest-point loop, principal-axes starts on all 500 sample points:
    ``n_start=None``) and the present one give the same transform bit for bit where start 0 wins,
    as on every phantom pair; the principal-axes start still finds its basin from 250 points."""
    import kneefm.geometry.sampling as sampling

    src, dst = _pair(kind)
    new = rigid_icp(src, dst)
    monkeypatch.setattr(sampling, "_farthest_point_sample", _row_wise_farthest_point_sample)
    monkeypatch.setattr(sampling, "_FPS_CACHE", type(sampling._FPS_CACHE)())
    old = rigid_icp(src, dst, n_start=None)
    assert new.candidate == old.candidate == 0
    assert np.array_equal(new.transform, old.transform) and new.score == old.score
    started = [k for k, s in enumerate(old.candidate_scores) if k and np.isfinite(s)]
    assert started and all(np.isfinite(new.candidate_scores[k]) for k in started)
