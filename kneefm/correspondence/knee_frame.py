"""The frame every rigid alignment starts from: the two knees aligned, not the scanner's axes.

Why. The rigid ICP (:mod:`kneefm.correspondence.icp`) used to start from the identity rotation:
the scanner frame was its orientation prior. A knee scanned, or its affine written, 20° turned
then settled in another basin, and its correspondence moved (phantom, 16 subjects, template to 15,
each subject rotated 10-20° with its vertices relabelled: registered template moved by 0.36-1.26
mm on average per structure, up to 4.2 mm on TB). A rigid motion of the scan must not change a
correspondence.

What. Start instead from the alignment of the two *knees*: the template's femur and tibia
surfaces together (:mod:`kneefm.geometry.knee_anchor`, ``Shape.anchor``) rigidly registered onto
the subject's, by the rigid ICP from the four proper principal-axes alignments of the two clouds,
the one of lowest symmetric closest-point score kept (no orientation cap; :func:`knee_alignment`).
Both bones together fix the frame well: the condyles, the plateau and both shafts leave no
near-symmetry for a wrong start to fit as well (on the 16-subject phantom a prototype on the full FB + TB
meshes was 0.7-6.3° from the true knee rotation, mean 2.6°, where the identity was 4.8-15.5° from it). Every
structure's ICP then starts from that rotation, centroids aligned, exactly as the plain ICP starts
from the identity; the 60° cap is measured from it. Principal axes, ICP steps and scores are all
equivariant, so the knee alignment, and everything started from it, moves with the scan
(``tests/reliability/test_rigid_invariance.py``).

Measured (``experiments/icp_ablation.py --methods plain kneefm kneefm-scanner``, 16-subject phantom,
template to 15 subjects, mean error mm FB / TB / FC / TCM / TCL; "moved": each subject rotated
10-20°, shifted <= 10 mm, relabelled): scanner frame 3.31 / 4.03 / 3.33 / 1.52 / 1.32 (moved 3.38 /
4.37 / 3.36 / 2.06 / 1.72, drift 0.89 mm on average); knee frame 3.36 / 4.01 / 3.25 / 1.53 / 1.39,
the same on the moved copies, drift 0.000 mm. The whole comparison, and its price (TCL 5 % worse
on scans that share the template's orientation), is in the ICP's module docstring.

Pairs without anchors (a dataset of surfaces without bone meshes, or a label mapping without FB
or TB) fall back to the scanner frame, with one warning: their correspondence then depends on the
scan's orientation, as before. ``align_frame="scanner"`` (``method.params.align_frame``) asks for the old behaviour.
"""

from __future__ import annotations

import collections
import hashlib
import logging

import numpy as np

from kneefm.errors import KneeFMError

log = logging.getLogger(__name__)

FRAMES = ("knee", "scanner")

_ALIGNMENTS: "collections.OrderedDict[bytes, np.ndarray]" = collections.OrderedDict()
_WARNED: set[str] = set()


def knee_alignment(template_anchor: np.ndarray, subject_anchor: np.ndarray) -> np.ndarray:
    """4×4 rigid transform template knee -> subject knee (module docstring), memoised per pair.

    Shapes: template_anchor (a, 3), subject_anchor (b, 3), world mm -> (4, 4).
    """
    from kneefm.correspondence.icp import rigid_icp

    A = np.ascontiguousarray(template_anchor, dtype=np.float64)
    B = np.ascontiguousarray(subject_anchor, dtype=np.float64)
    key = hashlib.blake2b(A.tobytes() + b"|" + B.tobytes(), digest_size=16).digest()
    if key not in _ALIGNMENTS:
        T = rigid_icp(A, B, candidates="pca", max_rotation_deg=None).transform
        _ALIGNMENTS[key] = np.round(T, 12)   # Open3D differs between calls by ~1e-14: keep runs reproducible
        while len(_ALIGNMENTS) > 4096:
            _ALIGNMENTS.popitem(last=False)
    return _ALIGNMENTS[key].copy()


def start_rotation(template, subject, align_frame: str = "knee") -> np.ndarray | None:
    """Rotation (3, 3) a template -> subject rigid alignment starts from; ``None``: the identity.

    ``align_frame="knee"``: the rotation of :func:`knee_alignment` of the two shapes' anchors (the
    scanner frame, with one warning, where either shape has none); ``"scanner"``: ``None``.
    """
    if align_frame not in FRAMES:
        raise KneeFMError(f"unknown align_frame {align_frame!r}; choose one of {FRAMES}")
    if align_frame == "scanner":
        return None
    a, b = getattr(template, "anchor", None), getattr(subject, "anchor", None)
    if a is None or b is None:
        missing = getattr(template if a is None else subject, "subject_id", "") or "a shape"
        if "missing" not in _WARNED:
            _WARNED.add("missing")
            log.warning("%s has no knee anchor points (its FB and TB surfaces): rigid alignments start from the "
                        "scanner frame, so correspondences depend on how the scans are oriented", missing)
        return None
    return knee_alignment(a, b)[:3, :3]
