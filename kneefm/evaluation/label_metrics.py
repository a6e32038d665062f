"""Per-structure overlap and surface metrics between two label maps on one grid."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from kneefm.errors import KneeFMError
from kneefm.evaluation.grid import resolve_affine
from kneefm.evaluation.overlap import dice, jaccard
from kneefm.evaluation.surface_metrics import surface_distance_metrics


def structure_metrics(pred_labels, ref_labels, labels: Mapping[str, int] | None = None,
                      affine=None, *, spacing=None, surface: bool = True
                      ) -> dict[str, dict[str, float]]:
    """Dice, Jaccard and (if ``surface``) HD / HD95 / ASSD per structure, ``pred`` vs ``ref``.

    Each structure's mask is ``labels == value`` in either map; the metrics follow
    :mod:`kneefm.evaluation.overlap` and :mod:`kneefm.evaluation.surface_metrics` (mm, empty
    masks: Dice 1.0 if both are empty, distances ``inf`` with a warning if one is).

    Returns:
        ``{structure: {"dice", "jaccard", "hausdorff", "hd95", "assd", "mean_ab", "mean_ba",
        "n_pred", "n_ref"}}`` — ``mean_ab`` is pred→ref, ``n_*`` are voxel counts.

    Shapes:
        pred_labels, ref_labels integer ``(X, Y, Z)``, equal shapes.
    """
    if labels is None:
        from kneefm.structures import DEFAULT_LABELS
        labels = DEFAULT_LABELS
    p, r = np.asarray(pred_labels), np.asarray(ref_labels)
    if p.ndim != 3 or p.shape != r.shape:
        raise KneeFMError(f"label maps must be 3-D with equal shapes, got {p.shape} and {r.shape}")
    if not (np.issubdtype(p.dtype, np.integer) and np.issubdtype(r.dtype, np.integer)):
        raise KneeFMError(f"label maps must be integer arrays, got {p.dtype} and {r.dtype}")
    aff = resolve_affine(affine, spacing)
    out: dict[str, dict[str, float]] = {}
    for name, value in labels.items():
        a, b = p == value, r == value
        row = {"dice": dice(a, b), "jaccard": jaccard(a, b),
               "n_pred": float(a.sum()), "n_ref": float(b.sum())}
        if surface:
            row.update(surface_distance_metrics(a, b, aff).as_dict())
        out[name] = row
    return out


__all__ = ["structure_metrics"]
