"""Pseudo-ground-truth correspondences between training shapes, for supervised FMNet.

The paper (Section 3) supervises FMNet with rigid-ICP maps between every ordered pair of its 50
training subjects, "used in both directions". :func:`icp_pseudo_ground_truth` runs one ICP per
*unordered* pair and derives both directions from it (:func:`icp_both_directions`), half the
ICPs of one per ordered pair, cached by content. :func:`true_maps` gives the phantom's
true maps in the same form, to measure what pseudo-ground-truth costs.

Capped pairs (:func:`training_pairs`, ``model.max_train_pairs``). All ordered pairs of ``n``
training subjects are ``n (n - 1)``, quadratic, while training draws only ``trainer.max_steps ×
model.batch_size`` of them (300 by default: 17 % of the 1722 pairs of 42 subjects). With a cap
``M < n (n - 1)`` the training pairs are ``M // 2`` unordered pairs, each in both directions from
its one ICP, chosen by a seeded, balanced greedy rule: each next pair joins the subject in the
fewest pairs so far to the one in the fewest among those it is not yet paired with (ties broken by
fresh seeded random keys). The subjects' pair counts then differ by at most 1 (42 subjects, 150
pairs: 7 or 8 each; 507 subjects, 2500 pairs: 9 or 10), at most 2 where the greedy rule paints
itself into a corner (7 % of all caps of 2-30 subjects, measured; the test checks both), the
choice depends on ``(n, M, seed)`` only, and the ICP count is ``min(n (n - 1), M) / 2``: constant
in ``n`` once the cap binds (OAI scale, 507 knees: the same 150 ICPs as 42 subjects). A cap of
``None`` or ``>= n (n - 1)`` gives every ordered pair, in the former order (the same training run).

Direction: ``maps[(i, j)][v]`` is the vertex of shape ``j`` matched to vertex ``v`` of shape ``i``.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from kneefm.cache import cached_npz, content_hash
from kneefm.correspondence.icp import icp_pointmap
from kneefm.errors import KneeFMError
from kneefm.parallel import parallel_map
from kneefm.progress import progress


def training_pairs(n: int, max_pairs: int | None = None, seed: int = 0) -> list[tuple[int, int]]:
    """Ordered training pairs ``(i, j)``, ``i != j``, of ``n`` subjects, at most ``max_pairs`` of them.

    ``max_pairs`` ``None`` or ``>= n (n - 1)``: every ordered pair, row by row. Otherwise the
    ``m = max_pairs // 2`` unordered pairs of the balanced greedy rule (module docstring), each as
    ``(i, j)`` and ``(j, i)``, sorted: ``2 m`` pairs, the subjects' counts of unordered pairs at
    most 1 apart (2 in rare corners). Deterministic in ``(n, max_pairs, seed)``.

    Cost: ``O(m n)`` (one pass over the subjects per pair), no ``n × n`` array.
    """
    n = int(n)
    if n < 2:
        raise KneeFMError(f"training pairs need at least 2 subjects, got {n}")
    if max_pairs is None or int(max_pairs) >= n * (n - 1):
        return [(a, b) for a in range(n) for b in range(n) if a != b]
    if int(max_pairs) < 2:
        raise KneeFMError(f"model.max_train_pairs must be at least 2 (one pair, both directions) or null, "
                          f"got {max_pairs}")
    rng = np.random.default_rng([int(seed), n, int(max_pairs)])
    degree = np.zeros(n)
    partners: list[set[int]] = [set() for _ in range(n)]
    chosen = []
    for _ in range(int(max_pairs) // 2):
        key = degree + rng.random(n)                 # degree first, the random key in [0, 1) breaks ties
        a = int(np.argmin(key))
        key[a] = np.inf
        key[list(partners[a])] = np.inf              # (a full partner set cannot occur: m < n (n - 1) / 2)
        b = int(np.argmin(key))
        partners[a].add(b)
        partners[b].add(a)
        degree[a] += 1
        degree[b] += 1
        chosen += [(a, b), (b, a)]
    return sorted(chosen)


def icp_both_directions(a, b, **params) -> tuple[np.ndarray, np.ndarray]:
    """One rigid ICP of shape ``a`` onto shape ``b`` and the point maps it induces both ways.

    With ``x_b = R x_a + t`` from ICP: ``a2b[v]`` = vertex of b nearest to ``R x_a,v + t`` and
    ``b2a[u]`` = vertex of a nearest to ``R^T (x_b,u - t)`` (the inverse transform). The paper's
    pseudo-ground-truth uses each ICP map "in both directions", so one ICP serves the ordered
    pairs (a, b) and (b, a). ``params`` go to :func:`~kneefm.correspondence.icp.rigid_icp`.

    Shapes:
        a.verts (n_a, 3), b.verts (n_b, 3) -> a2b (n_a,) int64 into b, b2a (n_b,) int64 into a
    """
    a2b, res = icp_pointmap(a, b, **params)
    T_inv = np.linalg.inv(res.transform)
    b_in_a = b.verts @ T_inv[:3, :3].T + T_inv[:3, 3]
    b2a = cKDTree(a.verts).query(b_in_a, workers=-1)[1].astype(np.int64)
    return a2b, b2a


class _IcpPoints(NamedTuple):
    """The parts of a Shape that :func:`icp_both_directions` reads: a tenth of its pickle (no
    faces, no eigenvectors) for each task sent to a worker process."""

    verts: np.ndarray
    normals: np.ndarray
    vertex_areas: np.ndarray


def icp_pseudo_ground_truth(shapes: list, pairs: list[tuple[int, int]], cache_dir: str | Path | None,
                            n_jobs: int = 1) -> dict[tuple[int, int], np.ndarray]:
    """ICP maps ``maps[(i, j)][v]`` = vertex of shape j matched to vertex v of shape i (cached).

    One ICP per *unordered* pair ``{i, j}`` (run from the smaller index onto the larger) gives
    both ``maps[(i, j)]`` and ``maps[(j, i)]`` (:func:`icp_both_directions`): half the ICPs of
    one per ordered pair.
    """
    unordered = sorted({(min(i, j), max(i, j)) for i, j in pairs if i != j})
    key = "icp_pseudo_gt_both_" + content_hash([content_hash(s.verts, s.faces) for s in shapes], unordered)

    def compute():
        points = [_IcpPoints(s.verts, s.normals, s.vertex_areas) for s in shapes]   # what a worker needs
        results = parallel_map(icp_both_directions, ((points[i], points[j]) for i, j in unordered), n_jobs)
        out = {}
        for (i, j), (fwd, bwd) in zip(unordered, progress(results, "ICP pseudo-ground-truth pairs",
                                                          total=len(unordered))):
            out[f"{i}_{j}"], out[f"{j}_{i}"] = fwd, bwd
        return out

    arrays = cached_npz(Path(cache_dir) / "fmnet" if cache_dir else None, key, compute)
    return {(i, j): arrays[f"{i}_{j}"] for i, j in pairs}


def true_maps(shapes: list, ids: list[str], pairs: list[tuple[int, int]], ground_truth) -> dict:
    """Phantom ground-truth maps, snapped to the nearest target vertex."""
    out = {}
    for i, j in pairs:
        landed = ground_truth.map_points(shapes[i].verts, ids[i], ids[j])
        out[(i, j)] = cKDTree(shapes[j].verts).query(landed)[1].astype(np.int64)
    return out
