import numpy as np
import pytest

from kneefm.correspondence.fmap_solvers import nearest_orthogonal
from kneefm.correspondence.pointmap import fmap_from_pointmap, pointmap_from_fmap
from kneefm.correspondence.refine import refine
from kneefm.errors import KneeFMError
from tests.helpers.meshes import make, permuted_copy


@pytest.fixture(scope="module")
def deformed_pair(bumpy):
    """Template and a permuted, slightly non-rigidly deformed copy; true t2s = perm."""
    T, v, f = bumpy
    v2, f2, perm = permuted_copy(v, f, seed=7)
    x = v2 / 30.0
    v2 = v2 * (1.0 + 0.04 * np.c_[np.sin(2 * x[:, 1]), np.cos(1.5 * x[:, 2]), np.sin(x[:, 0])])
    return T, make(v2, f2), perm


def mean_error(S, t2s, perm):
    return float(np.mean(np.linalg.norm(S.verts[t2s] - S.verts[perm], axis=1)))


@pytest.mark.parametrize("method,params", [("icp", {}), ("icp", {"n_samples": None}),
                                           ("zoomout", {"k_start": 15}), ("zoomout", {"n_samples": None})])
def test_refinement_improves_a_perturbed_map(deformed_pair, method, params):
    T, S, perm = deformed_pair
    k = 25
    C_gt = fmap_from_pointmap(perm, T, S, k)
    r = np.random.default_rng(0)
    C0 = nearest_orthogonal(C_gt + 1.0 * r.normal(size=C_gt.shape) / np.sqrt(k))
    before = mean_error(S, pointmap_from_fmap(C0, T, S), perm)
    C, t2s = refine(C0, T, S, method, n_iter=10, **params)
    after = mean_error(S, t2s, perm)
    floor = mean_error(S, pointmap_from_fmap(C_gt, T, S), perm)
    assert before > 1.0                               # mm: the perturbation matters
    assert after < 0.1 * before
    assert after < floor + 0.1
    if method == "icp":
        assert C.shape == (k, k) and np.allclose(C.T @ C, np.eye(k), atol=1e-8)
    else:
        assert C.shape == (S.k, S.k)


@pytest.mark.parametrize("method,params", [("icp", {}), ("icp", {"n_samples": None}), ("zoomout", {"k_start": 15}),
                                           ("zoomout", {"n_samples": None}), ("none", {})])
def test_final_src_returns_the_full_maps_matches_of_those_vertices(deformed_pair, method, params):
    T, S, perm = deformed_pair
    C_gt = fmap_from_pointmap(perm, T, S, 25)
    C0 = nearest_orthogonal(C_gt + 0.5 * np.random.default_rng(1).normal(size=C_gt.shape) / 5.0)
    rows = np.random.default_rng(2).choice(T.n_verts, 300, replace=False)
    C_all, t2s_all = refine(C0, T, S, method, n_iter=5, **params)
    C_rows, t2s_rows = refine(C0, T, S, method, n_iter=5, final_src=rows, **params)
    np.testing.assert_array_equal(C_rows, C_all)
    assert t2s_rows.shape == (300,)
    np.testing.assert_array_equal(t2s_rows, t2s_all[rows])


def test_zoomout_escapes_where_fixed_size_icp_stalls(deformed_pair):
    T, S, perm = deformed_pair
    k = 25
    C_gt = fmap_from_pointmap(perm, T, S, k)
    C0 = nearest_orthogonal(C_gt + 2.0 * np.random.default_rng(0).normal(size=C_gt.shape) / np.sqrt(k))
    icp_err = mean_error(S, refine(C0, T, S, "icp", n_iter=10)[1], perm)
    zo_err = mean_error(S, refine(C0, T, S, "zoomout", n_iter=0, n_samples=None)[1], perm)
    assert zo_err < 0.2 * icp_err


def test_refine_none_and_errors(deformed_pair):
    T, S, perm = deformed_pair
    C = fmap_from_pointmap(perm, T, S, 10)
    C2, t2s = refine(C, T, S, "none")
    assert np.array_equal(C2, C) and np.array_equal(t2s, pointmap_from_fmap(C, T, S))
    with pytest.raises(KneeFMError, match="unknown refinement"):
        refine(C, T, S, "bogus")
    with pytest.raises(KneeFMError, match="smaller than"):
        refine(C, T, S, "zoomout", k_max=5)


# --- the previous refinement loop, kept as the reference of the current one (kneefm issue 13) ---

def _previous_icp(C, T, S, n_iter, extra_src=None, extra_dst=None, n_samples=1000):
    """The former icp_refine: full ``Phi_dst C`` then row subsets, re-validated every iteration,
    all n_iter iterations unless the point map is a fixed point."""
    from kneefm.correspondence.pointmap import nearest_neighbours, spectral_embeddings
    from kneefm.correspondence.refine import sample_cell_areas, sample_vertices

    def pointmap(C, src=None, dst=None):
        a, b = spectral_embeddings(C, T, S)
        if extra_src is not None:
            a, b = np.concatenate([a, extra_src], 1), np.concatenate([b, extra_dst], 1)
        a = a if src is None else a[src]
        return nearest_neighbours(b, a) if dst is None else dst[nearest_neighbours(b[dst], a)]

    k_dst, k_src = C.shape
    sub_src = sample_vertices(T, n_samples)
    sub_dst = sample_vertices(S, None if n_samples is None else 2 * n_samples)
    w = sample_cell_areas(T, sub_src)
    t2s = pointmap(C, sub_src, sub_dst)
    for _ in range(n_iter):
        C = nearest_orthogonal(fmap_from_pointmap(t2s, T, S, (k_src, k_dst), sub_src, w))
        new = pointmap(C, sub_src, sub_dst)
        if np.array_equal(new, t2s):
            break
        t2s = new
    return C, (pointmap(C) if n_samples is not None else t2s)


def _previous_zoomout(C, T, S, k_max, n_samples=1000):
    """The former zoomout_refine (step 1, no extra iterations): full ``Phi_dst C``, then subsets."""
    from kneefm.correspondence.pointmap import nearest_neighbours
    from kneefm.correspondence.refine import sample_cell_areas, sample_vertices

    sub_src, sub_dst = sample_vertices(T, n_samples), sample_vertices(S, 2 * n_samples)
    w = sample_cell_areas(T, sub_src)
    t2s = sub_dst[nearest_neighbours((S.evecs[:, :C.shape[0]] @ C)[sub_dst], T.evecs[sub_src, :C.shape[1]])]
    for k in range(C.shape[0] + 1, k_max + 1):
        C = fmap_from_pointmap(t2s, T, S, k, sub_src, w)
        t2s = sub_dst[nearest_neighbours((S.evecs[:, :k] @ C)[sub_dst], T.evecs[:, :k][sub_src])]
    return C, nearest_neighbours(S.evecs[:, :k_max] @ C, T.evecs[:, :k_max])


@pytest.mark.parametrize("n_samples,extras", [(300, False), (300, True), (None, True)])
def test_icp_refine_equals_the_previous_loop(deformed_pair, n_samples, extras):
    """Same C and t2s as the former loop, for every iteration cap (the cycle exit is exact)."""
    from kneefm.correspondence.refine import icp_refine

    T, S, perm = deformed_pair
    k = 20
    C_gt = fmap_from_pointmap(perm, T, S, k)
    C0 = nearest_orthogonal(C_gt + 1.5 * np.random.default_rng(1).normal(size=C_gt.shape) / np.sqrt(k))
    e_T = e_S = None
    if extras:
        e_T, e_S = 0.01 * T.verts, 0.01 * S.verts
    for n_iter in (0, 1, 2, 3, 5, 10):
        C_ref, t_ref = _previous_icp(C0, T, S, n_iter, e_T, e_S, n_samples)
        C_new, t_new = icp_refine(C0, T, S, n_iter, e_T, e_S, n_samples)
        assert np.array_equal(t_new, t_ref), n_iter
        np.testing.assert_allclose(C_new, C_ref, rtol=0, atol=1e-13)


def test_zoomout_equals_the_previous_loop(deformed_pair):
    from kneefm.correspondence.refine import zoomout_refine

    T, S, perm = deformed_pair
    C0 = fmap_from_pointmap(perm, T, S, 10) + 0.05
    C_ref, t_ref = _previous_zoomout(C0, T, S, 20, 300)
    C_new, t_new = zoomout_refine(C0, T, S, k_max=20, n_samples=300)
    assert np.array_equal(t_new, t_ref)
    np.testing.assert_allclose(C_new, C_ref, rtol=0, atol=1e-13)


def _plain_zoomout(C, T, S, k_max, step, n_iter, n_samples):
    """ZoomOut with every one of its ``n_iter`` iterations at ``k_max`` run (no early exit)."""
    from kneefm.correspondence.pointmap import nearest_neighbours
    from kneefm.correspondence.refine import sample_cell_areas, sample_vertices

    sub_src, sub_dst = sample_vertices(T, n_samples), sample_vertices(S, 2 * n_samples)
    w = sample_cell_areas(T, sub_src)
    t2s = sub_dst[nearest_neighbours((S.evecs[:, :C.shape[0]] @ C)[sub_dst], T.evecs[sub_src, :C.shape[1]])]
    sizes = list(range(C.shape[0] + step, k_max + 1, step))
    if not sizes or sizes[-1] != k_max:
        sizes.append(k_max)
    for k in sizes + [k_max] * n_iter:
        C = fmap_from_pointmap(t2s, T, S, k, sub_src, w)
        t2s = sub_dst[nearest_neighbours((S.evecs[:, :k] @ C)[sub_dst], T.evecs[:, :k][sub_src])]
    return C, nearest_neighbours(S.evecs[:, :k_max] @ C, T.evecs[:, :k_max])


@pytest.mark.parametrize("step", [1, 4])
def test_zoomout_iterations_at_k_max_stop_exactly(deformed_pair, step):
    """The iterations at k_max end early on a repeated point map with the result of all of them."""
    from kneefm.correspondence.refine import zoomout_refine

    T, S, perm = deformed_pair
    C0 = fmap_from_pointmap(perm, T, S, 10) + 0.05
    for n_iter in (0, 1, 3, 10):
        C_ref, t_ref = _plain_zoomout(C0, T, S, 20, step, n_iter, 300)
        C_new, t_new = zoomout_refine(C0, T, S, k_max=20, step=step, n_iter=n_iter, n_samples=300)
        assert np.array_equal(t_new, t_ref), n_iter
        np.testing.assert_allclose(C_new, C_ref, rtol=0, atol=1e-13)


@pytest.mark.parametrize("seed", range(20))
def test_iterate_to_cycle_equals_plain_iteration(seed):
    """A random map on a small state space has cycles of every length: the shortcut must land on
    the state that n plain steps reach, for every n."""
    from kneefm.correspondence.refine import iterate_to_cycle

    r = np.random.default_rng(seed)
    f = r.integers(0, 12, size=12)
    step = lambda t: (float(f[t[0]]) * 10, np.array([f[t[0]]]))   # C_m tags the state
    x0 = np.array([int(r.integers(0, 12))])
    for n in range(0, 30):
        state, C = x0, "C0"
        for _ in range(n):
            C, state = step(state)
        C_fast, state_fast = iterate_to_cycle(step, "C0", x0, n)
        assert C_fast == C and np.array_equal(state_fast, state), (seed, n)


def test_sample_cell_areas_memo_equals_direct(bumpy):
    from scipy.spatial import cKDTree

    from kneefm.correspondence.refine import _CELL_CACHE, sample_cell_areas, sample_vertices

    T = bumpy[0]
    samples = sample_vertices(T, 200)
    direct = np.bincount(cKDTree(T.verts[samples]).query(T.verts)[1], weights=T.vertex_areas, minlength=200)
    first = sample_cell_areas(T, samples)
    first[:] = -1.0                                   # a caller's write must not reach the memo
    again = sample_cell_areas(T, samples)
    assert np.array_equal(again, direct) and np.isclose(again.sum(), T.area)
    other = sample_cell_areas(T, sample_vertices(T, 150))      # another sample: another entry
    assert len(other) == 150 and np.isclose(other.sum(), T.area)
    assert len(_CELL_CACHE) >= 2


def test_sample_vertices_memo_equals_direct(bumpy):
    from kneefm.correspondence.refine import sample_vertices
    from kneefm.geometry.sampling import farthest_point_indices

    T = bumpy[0]
    direct = np.sort(farthest_point_indices(T.verts, 300))
    first = sample_vertices(T, 300)
    first[:] = 0                                      # a caller's write must not reach the memo
    assert np.array_equal(sample_vertices(T, 300), direct)
    moved = make(T.verts + 1.0, T.faces)              # other positions: their own sample
    assert np.array_equal(sample_vertices(moved, 300), np.sort(farthest_point_indices(moved.verts, 300)))
    assert len(sample_vertices(T, 250)) == 250
