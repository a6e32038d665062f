"""Procrustes alignment (rigid or similarity, never a reflection) and generalised Procrustes analysis.

Convention for every transform here: ``aligned = s * X @ R.T + t`` with ``R`` a proper rotation
(``det R = +1``), ``t`` (3,) and ``s`` > 0 (``s = 1`` without scaling).

Orthogonal Procrustes (Kabsch / Umeyama): with centred ``X0``, ``Y0`` and ``H = X0.T @ Y0 = U S V^T``,
the rotation minimising ``||s X0 R^T - Y0||_F`` is ``R = V D U^T``, ``D = diag(1, 1, sign det(V U^T))``.
``D`` forbids reflections (the authors' code allowed them: a mirrored knee would be "aligned" by a
reflection). The optimal scale is ``s = tr(S D) / ||X0||_F^2``.

GPA (Gower 1975): centre all shapes; reference = the first shape; repeat: align every shape to the
reference, new mean = average of the aligned shapes, normalised (centred; with scaling, rescaled to
the mean centroid size of the inputs so that the result stays in mm; re-aligned rigidly to the
previous mean so that it cannot drift), until ``||mean_new - mean_old||_F / ||mean_old||_F < tol``.

Shapes:
    source, target: (n, 3) -> R (3, 3), t (3,), s float.
    shapes: (N, n, 3) -> aligned (N, n, 3), rotations (N, 3, 3), translations (N, 3), scales (N,), mean (n, 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kneefm.errors import KneeFMError


def _check_points(x: np.ndarray, name: str, batched: bool) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    want = 3 if batched else 2
    if x.ndim != want or x.shape[-1] != 3:
        raise KneeFMError(f"{name} must have shape {'(N, n, 3)' if batched else '(n, 3)'}, got {x.shape}")
    if not np.isfinite(x).all():
        raise KneeFMError(f"{name} contains NaN or inf")
    return x


def _batched_procrustes(src0: np.ndarray, dst0: np.ndarray, scaling: bool):
    """Best rotation (and scale) taking centred ``src0`` (B, n, 3) onto centred ``dst0`` (B or 1, n, 3)."""
    h = np.swapaxes(src0, 1, 2) @ dst0  # (B, 3, 3) = X0^T Y0 (dst0 broadcasts when it is (1, n, 3))
    u, sv, vt = np.linalg.svd(h)
    v = np.swapaxes(vt, 1, 2)
    d = np.sign(np.linalg.det(v @ np.swapaxes(u, 1, 2)))
    d[d == 0] = 1.0
    dmat = np.ones((len(h), 3))
    dmat[:, 2] = d
    rot = (v * dmat[:, None, :]) @ np.swapaxes(u, 1, 2)  # V D U^T
    if scaling:
        norm2 = np.einsum("bni,bni->b", src0, src0, optimize=True)
        scale = (sv * dmat).sum(1) / np.where(norm2 > 0, norm2, 1.0)
    else:
        scale = np.ones(len(h))
    return rot, scale


def procrustes_align(source: np.ndarray, target: np.ndarray, scaling: bool = False,
                     ) -> tuple[np.ndarray, np.ndarray, float]:
    """Rigid (or similarity) transform minimising ``||s source R^T + t - target||_F``, no reflection.

    Shapes: source (n, 3), target (n, 3) in correspondence -> R (3, 3) with det +1, t (3,), s.
    """
    source = _check_points(source, "source", False)
    target = _check_points(target, "target", False)
    if source.shape != target.shape:
        raise KneeFMError(f"source {source.shape} and target {target.shape} must have the same shape")
    cs, ct = source.mean(0), target.mean(0)
    rot, scale = _batched_procrustes((source - cs)[None], (target - ct)[None], scaling)
    r, s = rot[0], float(scale[0])
    return r, ct - s * cs @ r.T, s


def apply_transform(points: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
                    scale: float | np.ndarray = 1.0) -> np.ndarray:
    """``s * points @ R.T + t``; batched when points is (N, n, 3) with R (N,3,3), t (N,3), s (N,)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim == 2:
        return scale * points @ np.asarray(rotation).T + translation
    scale = np.broadcast_to(np.asarray(scale, dtype=np.float64), (points.shape[0],))
    return scale[:, None, None] * (points @ np.swapaxes(rotation, 1, 2)) + np.asarray(translation)[:, None, :]


@dataclass
class GPAResult:
    """Output of :func:`generalized_procrustes`; ``aligned[i] = s[i] * shapes[i] @ R[i].T + t[i]``."""

    aligned: np.ndarray       # (N, n, 3)
    rotations: np.ndarray     # (N, 3, 3), det +1
    translations: np.ndarray  # (N, 3)
    scales: np.ndarray        # (N,)
    mean: np.ndarray          # (n, 3), centred at the origin
    n_iter: int
    converged: bool


def generalized_procrustes(shapes: np.ndarray, scaling: bool = False, tol: float = 1e-10,
                           max_iter: int = 100, reference: int = 0) -> GPAResult:
    """Generalised Procrustes analysis of N shapes in correspondence (one joint point cloud each).

    See the module docstring for the algorithm. ``reference`` picks the initial reference shape
    (its orientation fixes the frame of the result).

    Shapes: shapes (N, n, 3) -> :class:`GPAResult`.
    """
    x = _check_points(shapes, "shapes", True)
    n_subj = x.shape[0]
    if not 0 <= reference < n_subj:
        raise KneeFMError(f"reference index {reference} outside 0..{n_subj - 1}")
    cent = x.mean(1)                       # (N,3)
    x0 = x - cent[:, None, :]
    size = np.sqrt(np.einsum("bni,bni->b", x0, x0))
    target_size = size.mean()
    mean = x0[reference].copy()
    if scaling and size[reference] > 0:
        mean *= target_size / size[reference]
    converged, it = False, 0
    for it in range(1, max_iter + 1):
        rot, scale = _batched_procrustes(x0, mean[None], scaling)
        new = np.einsum("b,bnj,bij->ni", scale, x0, rot, optimize=True) / n_subj  # mean of aligned shapes
        new -= new.mean(0)
        if scaling:
            nsz = np.linalg.norm(new)
            if nsz > 0:
                new *= target_size / nsz
        # keep the gauge: rigidly re-align the new mean to the previous one
        r_fix, _ = _batched_procrustes(new[None], mean[None], False)
        new = new @ r_fix[0].T
        change = np.linalg.norm(new - mean) / max(np.linalg.norm(mean), 1e-300)
        mean = new
        if change < tol:
            converged = True
            break
    rot, scale = _batched_procrustes(x0, mean[None], scaling)
    aligned = scale[:, None, None] * (x0 @ np.swapaxes(rot, 1, 2))
    trans = -scale[:, None] * np.einsum("bj,bij->bi", cent, rot)
    return GPAResult(aligned, rot, trans, scale, mean, it, converged)


def generalized_procrustes_per_structure(shapes: np.ndarray, slices: dict[str, slice], **kwargs
                                         ) -> tuple[np.ndarray, dict[str, GPAResult]]:
    """GPA of each structure's rows on its own (the paper aligns all structures jointly instead).

    Shapes: shapes (N, n, 3), slices {name: vertex-row slice} -> aligned (N, n, 3), {name: GPAResult}.
    """
    x = _check_points(shapes, "shapes", True)
    out = x.copy()
    results = {}
    for name, sl in slices.items():
        res = generalized_procrustes(x[:, sl], **kwargs)
        out[:, sl] = res.aligned
        results[name] = res
    return out, results
