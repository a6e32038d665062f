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
    """Yield ``(m, reconstructions (K, n, 3), targets (K, n, 3))`` with the first m modes (Eq. 10-11)."""
    y = _check_shapes(model, shapes, "shapes")
    if align:
        y = align_to_model(model, y)
    b = model.project(y)
    for m in _mode_counts(model, n_modes):
        yield int(m), model.instance(b[:, :m]) if m else np.broadcast_to(model.mean.reshape(-1, 3), y.shape), y


def generalisation(model: ShapeModel, shapes: np.ndarray, n_modes=None, align: bool = True,
                   distance: str = "mean", structures=None,
                   hook: Callable[[int, np.ndarray, np.ndarray], float | dict] | None = None) -> dict:
    """``G(m)`` for held-out shapes; ``structures`` restricts the distance to those rows.

    Returns ``{"n_modes": (M,), "distance": (M,) mean over shapes, "per_shape": (M, K), "hook": [..]}``.
    """
    rows = model.vertex_rows(structures)
    ms, g, per, extra = [], [], [], []
    for m, rec, tgt in reconstructions(model, shapes, n_modes, align):
        d = paired_distance(rec[:, rows], tgt[:, rows], distance)
        ms.append(m)
        g.append(d.mean())
        per.append(d)
        if hook is not None:
            extra.append(hook(m, rec, tgt))
    return {"n_modes": np.array(ms), "distance": np.array(g), "per_shape": np.array(per), "hook": extra}


def nearest_distances(samples: np.ndarray, shapes: np.ndarray, distance: str = "mean",
                      candidates: int | None = 10, chunk: int = 100) -> np.ndarray:
    """``min_j d(samples[s], shapes[j])`` for every sample (see module docstring for ``candidates``).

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
    k = len(shapes) if candidates is None else max(1, min(int(candidates), len(shapes)))
    cand = np.argpartition(sq, k - 1, axis=1)[:, :k] if k < len(shapes) else np.tile(np.arange(k), (n_s, 1))
    best = np.full(n_s, np.inf)
    for s0 in range(0, n_s, chunk):
        blk = samples[s0:s0 + chunk]
        for r in range(k):
            d = paired_distance(blk, shapes[cand[s0:s0 + chunk, r]], "mean")
            np.minimum(best[s0:s0 + chunk], d, out=best[s0:s0 + chunk])
    return best


def specificity(model: ShapeModel, training_shapes: np.ndarray, n_modes=None, n_samples: int = 500,
                distribution: str = "uniform", rng: np.random.Generator | int | None = 0,
                distance: str = "mean", structures=None, bound: float = 3.0,
                candidates: int | None = 10) -> dict:
    """``S(m)`` for the requested mode counts (default 1..c).

    Returns ``{"n_modes": (M,), "specificity": (M,), "std": (M,), "per_sample": (M, S)}``.
    """
    y = _check_shapes(model, training_shapes, "training shapes")
    ms = _mode_counts(model, n_modes)
    rows = model.vertex_rows(structures)
    coeffs = model.sample_coefficients(n_samples, rng, distribution, bound)
    mean = model.mean.reshape(-1, 3)[rows]
    y = y[:, rows] - mean                     # centre on the model mean (better conditioning)
    modes = model.modes[model.coordinate_index(structures)]   # (3 n_rows, c)
    spec, std, per = [], [], []
    for m in ms:
        samples = (coeffs[:, :m] @ modes[:, :m].T).reshape(n_samples, len(rows), 3)
        d = nearest_distances(samples, y, distance, candidates)
        spec.append(d.mean())
        std.append(d.std())
        per.append(d)
    return {"n_modes": ms, "specificity": np.array(spec), "std": np.array(std), "per_sample": np.array(per)}
