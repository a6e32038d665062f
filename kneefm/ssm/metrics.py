"""Shape-model quality measures: compactness, generalisation, specificity (Davies 2002; Styner 2003).

Distance between two corresponded shapes ``a``, ``b`` (n, 3): the mean per-vertex Euclidean
distance ``d(a, b) = (1/n) sum_i ||a_i - b_i||`` in mm (``distance="mean"``, the default), or the
RMS ``sqrt((1/n) sum_i ||a_i - b_i||^2)`` (``distance="rms"``). Both are taken in the model frame
(shapes aligned by GPA / Procrustes to the model), with no further per-pair alignment.

- Compactness ``C(m) = sum_{k<=m} lambda_k / sum_k lambda_k`` (cumulative explained variance; the
  denominator is the total variance of the training data, including discarded modes).
- Generalisation ``G(m) = (1/K) sum_j d(Y_j, mean + P_m P_m^T Omega (Y_j - mean))`` over K held-out
  shapes ``Y_j`` (rigidly aligned to the model mean first when ``align=True``). A ``hook(m,
  reconstructions (K, n, 3), targets (K, n, 3))`` can add further measures (e.g. the Dice of the
  voxelised reconstructions, from :mod:`kneefm.evaluation`).
- Specificity ``S(m) = (1/S) sum_s min_j d(X_s(m), Y_j)`` over S (500) random instances
  ``X_s(m) = mean + sum_{k<=m} b_sk P_k`` with ``b_sk ~ U(-3 sqrt(lambda_k), 3 sqrt(lambda_k))``
  (or Gaussian) and the N training shapes ``Y_j``. The same draws are truncated for every m.

Nearest training shape. RMS distances to all training shapes come from one matrix product
(``||a - b||^2 = ||a||^2 + ||b||^2 - 2 a.b``, exact). For the mean distance, exhaustive search
costs S * N * n square roots (2.5e9 for 500 x 250 x 20K vertices, minutes per mode count), so
by default the exact mean distance is evaluated only for the ``candidates`` (10) training shapes
nearest in RMS, and the minimum is taken over those. Mean and RMS distance order shapes almost
identically (their ratio depends only on the spread of per-vertex distances), so this equals the
exhaustive minimum in practice; ``candidates=None`` gives the exhaustive, guaranteed-exact search.

How :func:`specificity` computes it (the same numbers as forming every sample, faster):

- the squared distances of the pre-selection are taken in the model's coefficient space: with
  the part's mode rows ``P`` (3n_r x c), the centred training shapes ``Y_j`` (3n_r,), the Gram
  matrix ``G = P^T P`` and the projections ``Q_j = P^T Y_j``, a sample ``X_s(m) = P_m b_s`` has
  ``||X_s - Y_j||^2 = b_s^T G_mm b_s + ||Y_j||^2 - 2 b_s^T Q_j[:m]`` — exact, O(S N m) instead of
  O(S N n) (``P`` need not be orthonormal over the part's rows: SOMOS parts, single structures);
- the exact mean distances are evaluated only for the candidates that can still be the nearest:
  a lower bound from vertex groups (``sum_i ||e_i|| >= sum_g ||sum_{i in g} e_i||``, groups of
  ~16 neighbouring vertices, :func:`spatial_groups`) orders them and rules out those whose bound
  exceeds the best distance found (:func:`_nearest_mean`). On a 30-subject, 5-structure phantom
  run the bound is within ~2-4 % of the distance and ~1.1-1.5 of the 10 candidates are evaluated
  per sample. The minimum is the same as over all candidates;
- exact distances use planar coordinates (x, y, z planes of n_r values), samples formed only
  in chunks, float64 throughout and per vertex the operations of :func:`paired_distance`, so
  they agree with forming every sample to round-off (measured: 4e-16 relative).

Shapes: shapes (K, n, 3), model with n vertices -> arrays indexed by the requested mode counts.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from kneefm.errors import KneeFMError
from kneefm.ssm.gpa import procrustes_align
from kneefm.ssm.model import ShapeModel

DISTANCES = ("mean", "rms")


def paired_distance(a: np.ndarray, b: np.ndarray, distance: str = "mean") -> np.ndarray:
    """Distance between corresponding shapes ``a[k]`` and ``b[k]``. Shapes: (K, n, 3) x2 -> (K,)."""
    diff = a - b
    diff *= diff
    sq = diff.sum(-1)
    if distance == "mean":
        return np.sqrt(sq).mean(1)
    if distance == "rms":
        return np.sqrt(sq.mean(1))
    raise KneeFMError(f"distance must be one of {DISTANCES}, got {distance!r}")


def compactness(model: ShapeModel) -> np.ndarray:
    """Cumulative explained variance ``C(m)``, m = 1..c. Shapes: -> (c,)."""
    return np.cumsum(model.eigenvalues) / model.total_variance


def _mode_counts(model: ShapeModel, n_modes) -> np.ndarray:
    ms = np.arange(1, model.n_modes + 1) if n_modes is None else np.atleast_1d(np.asarray(n_modes, dtype=int))
    if len(ms) == 0 or ms.min() < 0 or ms.max() > model.n_modes:
        raise KneeFMError(f"mode counts must be in 0..{model.n_modes}, got {ms}")
    return ms


def _check_shapes(model: ShapeModel, shapes: np.ndarray, name: str) -> np.ndarray:
    y = np.asarray(shapes, dtype=np.float64)
    if y.ndim != 3 or y.shape[1:] != (model.n_points, 3):
        raise KneeFMError(f"{name} must be (K, {model.n_points}, 3), got {y.shape}")
    if not np.isfinite(y).all():
        raise KneeFMError(f"{name} contain NaN or inf")
    return y


def align_to_model(model: ShapeModel, shapes: np.ndarray) -> np.ndarray:
    """Rigidly align each shape (no scaling, no reflection) to the model mean. Shapes: (K, n, 3)."""
    mean = model.mean.reshape(-1, 3)
    out = np.empty_like(shapes)
    for k, y in enumerate(shapes):
        r, t, _ = procrustes_align(y, mean)
        out[k] = y @ r.T + t
    return out


def reconstructions(model: ShapeModel, shapes: np.ndarray, n_modes=None, align: bool = True):
    """Yield ``(m, reconstructions (K, n, 3), targets (K, n, 3))`` with the first m modes (Eq. 10-11).

    ``rec_m = mean + P[:, :m] b[:, :m]`` is built incrementally along ascending mode counts,
    ``rec_m = rec_m' + P[:, m':m] b[:, m':m]``, so all of 1..c cost O(c K n) instead of the
    O(c^2 K n) of one :meth:`~kneefm.ssm.model.ShapeModel.instance` per count (507 subjects:
    c ~ 350 modes, minutes). Equal to ``instance`` up to float rounding (summation order). The
    yielded array is reused by the next count: copy it to keep it.
    """
    y = _check_shapes(model, shapes, "shapes")
    if align:
        y = align_to_model(model, y)
    b = model.project(y)
    flat = np.broadcast_to(model.mean, (len(y), model.mean.size)).copy()      # (K, 3n): rec_0
    done = 0
    for m in _mode_counts(model, n_modes):
        m = int(m)
        if m < done:                                  # counts out of order: start again from the mean
            flat[:] = model.mean
            done = 0
        if m > done:
            flat += b[:, done:m] @ model.modes[:, done:m].T
            done = m
        yield m, flat.reshape(len(y), model.n_points, 3), y


def generalisation(model: ShapeModel, shapes: np.ndarray, n_modes=None, align: bool = True,
                   distance: str = "mean", structures=None,
                   hook: Callable[[int, np.ndarray, np.ndarray], float | dict] | None = None) -> dict:
    """``G(m)`` for held-out shapes; ``structures`` restricts the distance to those rows.

    Without a ``hook`` the curves are accumulated over blocks of vertices
    (:func:`_generalisation_distances`); a ``hook(m, reconstructions, targets)`` sees whole
    reconstructions (:func:`reconstructions`).

    Returns ``{"n_modes": (M,), "distance": (M,) mean over shapes, "per_shape": (M, K), "hook": [..]}``.
    """
    rows = model.vertex_rows(structures)
    if hook is None:
        ms = _mode_counts(model, n_modes)
        per = _generalisation_distances(model, shapes, ms, align, distance, rows)
        return {"n_modes": np.asarray(ms), "distance": per.mean(1), "per_shape": per, "hook": []}
    if len(rows) == model.n_points:       # every row (sorted, unique): no copy of the shapes per count
        rows = slice(None)
    ms, g, per, extra = [], [], [], []
    for m, rec, tgt in reconstructions(model, shapes, n_modes, align):
        d = paired_distance(rec[:, rows], tgt[:, rows], distance)
        ms.append(m)
        g.append(d.mean())
        per.append(d)
        extra.append(hook(m, rec, tgt))
    return {"n_modes": np.array(ms), "distance": np.array(g), "per_shape": np.array(per), "hook": extra}


#: vertices per block of :func:`_generalisation_distances` (K shapes x 3 x 2048 doubles stay in cache)
_BLOCK_VERTICES = 2048


def _generalisation_distances(model: ShapeModel, shapes: np.ndarray, ms: np.ndarray, align: bool,
                              distance: str, rows: np.ndarray, block: int = _BLOCK_VERTICES) -> np.ndarray:
    """Per-shape distances ``d_k(m)`` between each shape and its m-mode reconstruction, (M, K).

    The same numbers as :func:`reconstructions` + :func:`paired_distance` (up to summation
    order), computed one block of vertices at a time: within a block the reconstruction is
    updated along the mode counts (``rec_m = rec_m' + P[:, m':m] b[:, m':m]``) and each count adds
    the block's sum of vertex distances (``mean``) or squared distances (``rms``). The whole
    curve then streams the shapes through memory once instead of once per mode count (507 knees:
    ~300 counts of 100 x 60000 coordinates). Only the ``rows`` that are measured are rebuilt.
    """
    if distance not in DISTANCES:
        raise KneeFMError(f"distance must be one of {DISTANCES}, got {distance!r}")
    y = _check_shapes(model, shapes, "shapes")
    if align:
        y = align_to_model(model, y)
    b = model.project(y)                                                   # (K, c)
    c = model.modes.shape[1]
    modes = model.modes.reshape(model.n_points, 3, c)
    mean = model.mean.reshape(model.n_points, 3)
    sums = np.zeros((len(ms), len(y)))
    for start in range(0, len(rows), block):
        r = rows[start:start + block]
        # a block's coordinates ordered x of its B vertices, then y, then z: the sum over xyz adds slabs
        basis = np.ascontiguousarray(modes[r].transpose(2, 1, 0).reshape(c, -1))   # (c, 3B)
        first = mean[r].T.reshape(-1)                                              # (3B,)
        target = np.ascontiguousarray(y[:, r].transpose(0, 2, 1).reshape(len(y), -1))  # (K, 3B)
        rec = np.broadcast_to(first, target.shape).copy()
        diff = np.empty_like(rec)
        slabs = diff.reshape(len(y), 3, len(r))
        sq = np.empty((len(y), len(r)))
        done = 0
        for j, m in enumerate(ms):
            m = int(m)
            if m < done:                              # counts out of order: start again from the mean
                rec[:] = first
                done = 0
            if m > done:
                rec += b[:, done:m] @ basis[done:m]
                done = m
            np.subtract(rec, target, out=diff)
            np.multiply(diff, diff, out=diff)
            np.add(slabs[:, 0], slabs[:, 1], out=sq)
            sq += slabs[:, 2]                                                      # (K, B) squared distances
            if distance == "mean":
                np.sqrt(sq, out=sq)
            sums[j] += sq.sum(1)
    per = sums / len(rows)
    return per if distance == "mean" else np.sqrt(per)


def _planar(points: np.ndarray) -> np.ndarray:
    """Coordinates as x, y, z planes. Shapes: (K, n, 3) -> (K, 3, n) contiguous float64."""
    return np.ascontiguousarray(np.asarray(points, dtype=np.float64).transpose(0, 2, 1))


def _candidates(sq: np.ndarray, candidates: int | None) -> np.ndarray:
    """Indices of the ``candidates`` smallest entries of each row (all columns for None).

    Shapes: sq (S, N) -> (S, k).
    """
    n_s, n_t = sq.shape
    k = n_t if candidates is None else max(1, min(int(candidates), n_t))
    if k < n_t:
        return np.argpartition(sq, k - 1, axis=1)[:, :k]
    return np.tile(np.arange(k), (n_s, 1))


#: coordinates per chunk of samples (the (chunk, 3, n) arrays of :func:`_nearest_mean`, ~2M)
_CHUNK_ELEMENTS = 1 << 21
#: vertices per group of the lower bound (:func:`spatial_groups`)
_GROUP_SIZE = 16
#: a candidate is evaluated exactly unless its lower bound exceeds the best distance so far by
#: this relative margin (far above the round-off of bound and distance, ~1e-15; far below the
#: gap between them, a few %)
_PRUNE_MARGIN = 1e-4


def spatial_groups(points: np.ndarray, size: int = _GROUP_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """Partition of the vertices into compact groups of at most ``size``: the leaves of a
    median split along the longest side of each group's bounding box (deterministic).

    Shapes: points (n, 3) -> order (n,) (the vertices group by group), starts (G,) (first
    position of each group in ``order``; for :func:`numpy.add.reduceat`).
    """
    pts = np.asarray(points, dtype=np.float64)
    done, todo = [], [np.arange(len(pts))]
    while todo:
        idx = todo.pop()
        if len(idx) <= size:
            done.append(idx)
            continue
        p = pts[idx]
        axis = int(np.argmax(p.max(0) - p.min(0)))
        half = len(idx) // 2
        part = np.argpartition(p[:, axis], half)
        todo += [idx[part[half:]], idx[part[:half]]]
    return np.concatenate(done), np.cumsum([0] + [len(g) for g in done[:-1]])


def _norm_sums(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``sum_i ||a_i - b_i||`` over the last axis of planar arrays (broadcast), in the precision of
    the inputs, per vertex ``sqrt((dx^2 + dy^2) + dz^2)`` as :func:`paired_distance` computes it,
    summed in float64. Shapes: (..., 3, n) x2 -> (...)."""
    diff = a - b
    diff *= diff
    d = diff[..., 0, :]
    d += diff[..., 1, :]
    d += diff[..., 2, :]
    np.sqrt(d, out=d)
    return d.sum(-1, dtype=np.float64)


def _nearest_mean(samples: Callable[[np.ndarray], np.ndarray], sample_groups: Callable[[np.ndarray], np.ndarray],
                  targets: np.ndarray, target_groups: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """``min_r d_mean(X_s, Y_{cand[s, r]})`` for every sample s, exactly, evaluating few candidates.

    Lower bound: for any partition of the vertices into groups g, the triangle inequality gives
    ``sum_i ||e_i|| >= sum_g ||sum_{i in g} e_i||`` (e_i = X_si - Y_ji), and the group sums of a
    difference are the differences of the group sums. With compact groups of ~16 vertices
    (:func:`spatial_groups`; the deformation between shapes is smooth) the bound is within a
    few % of the distance at 1/16 of its cost. The candidates are taken in increasing bound;
    one is evaluated exactly only while its bound is below the best distance so far (times
    ``1 + _PRUNE_MARGIN``), so the minimum is that over all candidates (typically 1-2 of 10
    are evaluated).

    ``samples(idx)`` / ``sample_groups(idx)`` give samples ``idx`` and their group sums in planar
    layout; exact distances by :func:`_norm_sums` (float64 inputs: float64 throughout).

    Shapes: samples -> (len(idx), 3, n), sample_groups -> (len(idx), 3, G), targets (N, 3, n),
    target_groups (N, 3, G), cand (S, k) -> (S,).
    """
    n_s, k = cand.shape
    n, n_groups = targets.shape[2], target_groups.shape[2]
    lower = np.empty((n_s, k))
    step = max(1, _CHUNK_ELEMENTS // (k * 3 * n_groups))
    for s0 in range(0, n_s, step):
        idx = np.arange(s0, min(s0 + step, n_s))
        lower[idx] = _norm_sums(target_groups[cand[idx]], sample_groups(idx)[:, None]) / n
    order = np.argsort(lower, axis=1, kind="stable")
    cand, lower = np.take_along_axis(cand, order, 1), np.take_along_axis(lower, order, 1)
    best = np.full(n_s, np.inf)
    step = max(1, _CHUNK_ELEMENTS // (3 * n))
    for r in range(k):
        active = np.flatnonzero(lower[:, r] < best * (1 + _PRUNE_MARGIN))
        for s0 in range(0, len(active), step):
            idx = active[s0:s0 + step]
            d = _norm_sums(targets[cand[idx, r]], samples(idx)) / n
            best[idx] = np.minimum(best[idx], d)
    return best


def _group_sums(planar: np.ndarray, groups: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Sums of planar coordinates over the vertex groups. Shapes: (..., n) -> (..., G)."""
    order, starts = groups
    return np.add.reduceat(planar[..., order], starts, axis=-1)


def nearest_distances(samples: np.ndarray, shapes: np.ndarray, distance: str = "mean",
                      candidates: int | None = 10) -> np.ndarray:
    """``min_j d(samples[s], shapes[j])`` for every sample (see module docstring for ``candidates``).

    The mean distance is exact in float64 (:func:`_nearest_mean`, groups of the shapes' mean).

    Shapes: samples (S, n, 3), shapes (N, n, 3) -> (S,).
    """
    if distance not in DISTANCES:
        raise KneeFMError(f"distance must be one of {DISTANCES}, got {distance!r}")
    n_s, n = samples.shape[0], samples.shape[1]
    a = samples.reshape(n_s, -1)
    b = shapes.reshape(len(shapes), -1)
    sq = np.clip((a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2 * a @ b.T, 0, None)  # (S, N)
    if distance == "rms":
        return np.sqrt(sq.min(1) / n)
    groups = spatial_groups(np.asarray(shapes, dtype=np.float64).mean(0))
    x, y = _planar(samples), _planar(shapes)
    xg = _group_sums(x, groups)
    return _nearest_mean(lambda idx: x[idx], lambda idx: xg[idx], y, _group_sums(y, groups),
                         _candidates(sq, candidates))


def specificity(model: ShapeModel, training_shapes: np.ndarray, n_modes=None, n_samples: int = 500,
                distribution: str = "uniform", rng: np.random.Generator | int | None = 0,
                distance: str = "mean", structures=None, bound: float = 3.0,
                candidates: int | None = 10) -> dict:
    """``S(m)`` for the requested mode counts (default 1..c).

    Returns ``{"n_modes": (M,), "specificity": (M,), "std": (M,), "per_sample": (M, S)}``.
    """
    y = _check_shapes(model, training_shapes, "training shapes")
    if distance not in DISTANCES:
        raise KneeFMError(f"distance must be one of {DISTANCES}, got {distance!r}")
    ms = _mode_counts(model, n_modes)
    rows = model.vertex_rows(structures)
    n = len(rows)
    coeffs = model.sample_coefficients(n_samples, rng, distribution, bound)      # (S, c)
    mean = model.mean.reshape(-1, 3)[rows]
    y = y[:, rows] - mean                     # centre on the model mean (better conditioning)
    modes = model.modes[model.coordinate_index(structures)]   # (3 n_r, c), per vertex x, y, z
    # coefficient-space pre-selection (module docstring): G = P^T P, Q_j = P^T Y_j, ||Y_j||^2
    flat = y.reshape(len(y), -1)
    gram, proj, yy = modes.T @ modes, flat @ modes, np.einsum("ij,ij->i", flat, flat)
    # the modes with planar rows (x of every vertex, then y, then z): samples come out planar
    modes_planar = np.ascontiguousarray(modes.reshape(n, 3, -1).transpose(2, 1, 0))    # (c, 3, n_r)
    if distance == "mean":
        groups = spatial_groups(mean)
        y_planar = _planar(y)
        targets = y_planar
        target_groups = _group_sums(y_planar, groups)              # (N, 3, G)
        modes_groups = _group_sums(modes_planar, groups)           # (c, 3, G)
    spec, std, per = [], [], []
    for m in ms:
        b = coeffs[:, :m]
        sq = np.clip(np.einsum("si,ij,sj->s", b, gram[:m, :m], b)[:, None] + yy[None, :] - 2 * b @ proj[:, :m].T,
                     0, None)                                                   # (S, N)
        if distance == "rms":
            d = np.sqrt(sq.min(1) / n)
        else:
            p, pg = modes_planar[:m].reshape(m, 3 * n), modes_groups[:m].reshape(m, target_groups[0].size)
            d = _nearest_mean(lambda idx: (coeffs[idx, :m] @ p).reshape(len(idx), 3, n),
                              lambda idx: (coeffs[idx, :m] @ pg).reshape(len(idx), *target_groups.shape[1:]),
                              targets, target_groups, _candidates(sq, candidates))
        spec.append(d.mean())
        std.append(d.std())
        per.append(d)
    return {"n_modes": ms, "specificity": np.array(spec), "std": np.array(std), "per_sample": np.array(per)}
