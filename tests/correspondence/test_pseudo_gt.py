import numpy as np
import pytest

from tests.helpers.meshes import make, permuted_copy, rotation


def test_pseudo_ground_truth_uses_one_icp_per_unordered_pair_in_both_directions(bumpy, tmp_path, monkeypatch):
    """A relabelled, rigidly moved copy: both directions must be the exact permutation and its inverse,
    from one ICP per unordered pair, and a second call must come from the cache."""
    import kneefm.correspondence.pseudo_gt as pseudo_gt

    T, v, f = bumpy
    R, t = rotation([0.2, 1.0, -0.4], 25.0), np.array([5.0, -8.0, 3.0])
    v2, f2, perm = permuted_copy(v @ R.T + t, f, seed=7)        # v2[perm[i]] = moved v[i]
    shapes = [T, make(v2, f2)]
    calls = []
    real = pseudo_gt.icp_pointmap
    monkeypatch.setattr(pseudo_gt, "icp_pointmap", lambda a, b: calls.append(1) or real(a, b))
    maps = pseudo_gt.icp_pseudo_ground_truth(shapes, [(0, 1), (1, 0)], tmp_path)
    assert len(calls) == 1
    assert np.array_equal(maps[(0, 1)], perm)
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(len(perm))
    assert np.array_equal(maps[(1, 0)], inverse)
    again = pseudo_gt.icp_pseudo_ground_truth(shapes, [(1, 0)], tmp_path)   # same unordered pair: cached
    assert len(calls) == 1 and list(again) == [(1, 0)]
    assert np.array_equal(again[(1, 0)], inverse)


def test_true_maps_snap_the_ground_truth_to_the_nearest_target_vertex(bumpy):
    """With a ground truth that moves every point rigidly, the true map of a moved copy is the identity."""
    from kneefm.correspondence.pseudo_gt import true_maps

    T, v, f = bumpy
    R, t = rotation([1.0, 0.0, 0.0], 10.0), np.array([1.0, 2.0, 3.0])
    S = make(v @ R.T + t, f)

    class RigidTruth:
        def map_points(self, points, src_id, dst_id):
            return points @ R.T + t if (src_id, dst_id) == ("a", "b") else (points - t) @ R

    maps = true_maps([T, S], ["a", "b"], [(0, 1), (1, 0)], RigidTruth())
    assert np.array_equal(maps[(0, 1)], np.arange(T.n_verts))
    assert np.array_equal(maps[(1, 0)], np.arange(S.n_verts))


# ---------------------------------------------------------------------------- capped training pairs
def _unordered_counts(pairs, n):
    return np.bincount([i for i, j in pairs if i < j] + [j for i, j in pairs if i < j], minlength=n)


def test_training_pairs_uncapped_are_every_ordered_pair_in_the_former_order():
    from kneefm.correspondence.pseudo_gt import training_pairs

    every = [(a, b) for a in range(6) for b in range(6) if a != b]
    assert training_pairs(6, None) == every
    assert training_pairs(6, 30) == every and training_pairs(6, 10 ** 6, seed=3) == every


@pytest.mark.parametrize("n,cap", [(42, 300), (42, 301), (42, 1720), (507, 300), (507, 5000), (9, 40)])
def test_training_pairs_capped_are_balanced_both_ways_and_seeded(n, cap):
    """At most ``cap`` distinct ordered pairs, each with its reverse (one ICP), no self-pairs, every
    subject in the same number of unordered pairs up to 1, the same list for the same seed only."""
    from kneefm.correspondence.pseudo_gt import training_pairs

    pairs = training_pairs(n, cap, seed=0)
    assert len(pairs) == 2 * (cap // 2) and len(set(pairs)) == len(pairs)
    assert all(i != j and 0 <= i < n and 0 <= j < n for i, j in pairs)
    assert set(pairs) == {(j, i) for i, j in pairs}
    counts = _unordered_counts(pairs, n)
    assert counts.sum() == cap // 2 * 2 and counts.max() - counts.min() <= 1
    assert training_pairs(n, cap, seed=0) == pairs
    assert training_pairs(n, cap, seed=1) != pairs


def test_training_pairs_stay_near_balanced_for_every_cap_of_small_cohorts():
    """Every cap of 2-12 subjects: pair counts at most 2 apart (the greedy rule's corners), and at
    most 1 apart in the large majority of caps."""
    from kneefm.correspondence.pseudo_gt import training_pairs

    spreads = []
    for n in range(2, 13):
        for cap in range(2, n * (n - 1), 2):
            counts = _unordered_counts(training_pairs(n, cap, seed=0), n)
            spreads.append(counts.max() - counts.min())
    assert max(spreads) <= 2 and np.mean(np.array(spreads) <= 1) > 0.85


def test_training_pairs_bad_input():
    from kneefm.correspondence.pseudo_gt import training_pairs
    from kneefm.errors import KneeFMError

    with pytest.raises(KneeFMError, match="at least 2 subjects"):
        training_pairs(1, None)
    with pytest.raises(KneeFMError, match="max_train_pairs"):
        training_pairs(10, 1)
