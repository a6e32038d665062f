"""Volume-overlap scores of two binary masks on the same grid: Dice and Jaccard.

Both count voxels, so they need no spacing (on one grid every voxel has the same volume).

Conventions for empty masks: two empty masks agree perfectly (score 1.0); one empty and one
non-empty mask share nothing (score 0.0).
"""

from __future__ import annotations

import numpy as np

from kneefm.evaluation.grid import check_mask


def _counts(a, b) -> tuple[int, int, int]:
    a = check_mask(a, "mask a")
    b = check_mask(b, "mask b", a.shape)
    return int(np.count_nonzero(a & b)), int(np.count_nonzero(a)), int(np.count_nonzero(b))


def dice(a, b) -> float:
    """Dice coefficient ``2 |A ∩ B| / (|A| + |B|)``; 1.0 when both masks are empty.

    Shapes:
        a, b bool (or numeric, nonzero = inside) ``(X, Y, Z)``, equal shapes; returns a float in [0, 1].
    """
    inter, na, nb = _counts(a, b)
    return 1.0 if na + nb == 0 else 2.0 * inter / (na + nb)


def jaccard(a, b) -> float:
    """Jaccard index ``|A ∩ B| / |A ∪ B|`` (= Dice / (2 - Dice)); 1.0 when both are empty.

    Shapes:
        a, b bool ``(X, Y, Z)``, equal shapes; returns a float in [0, 1].
    """
    inter, na, nb = _counts(a, b)
    union = na + nb - inter
    return 1.0 if union == 0 else inter / union


__all__ = ["dice", "jaccard"]
