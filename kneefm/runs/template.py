"""Choose the template subject: the training subject closest to the population median.

The paper fixes the vertex order by "a reference subject ... close to the average subject".
Without correspondences an average shape is not yet defined, so kneefm summarises each
training label map by, per structure, its volume and the square roots of the three principal
moments of its voxel cloud (world mm). Features are z-scored over the training set and the
subject with the smallest Euclidean distance to the median feature vector is the template.
Every structure enters, so runs for different structures share one template.
"""

from __future__ import annotations

import numpy as np
from nibabel.affines import apply_affine

from kneefm.data.folder import LabelMapFolder
from kneefm.errors import KneeFMError
from kneefm.structures import STRUCTURES


def label_map_features(dataset: LabelMapFolder, subject_id: str) -> np.ndarray:
    """``(5 * 4,)`` volume (ml) and sqrt principal moments (mm) of each structure."""
    lm = dataset.read(subject_id)
    voxel_ml = abs(np.linalg.det(lm.affine[:3, :3])) / 1000.0
    feats = []
    for s in STRUCTURES:
        try:
            mask = dataset.structure_mask(lm, s)
        except KneeFMError:
            feats.extend([np.nan] * 4)
            continue
        idx = np.argwhere(mask)[::7]  # a subsample is plenty for second moments
        pts = apply_affine(lm.affine, idx)
        moments = np.sqrt(np.maximum(np.linalg.eigvalsh(np.cov(pts.T)), 0))
        feats.extend([mask.sum() * voxel_ml, *moments])
    return np.asarray(feats)


def cached_label_map_features(dataset: LabelMapFolder, subject_id: str, cache_dir=None) -> np.ndarray:
    """:func:`label_map_features`, cached by the subject's ``subject_key`` (its files' content,
    the label mapping, its side and mirroring)."""
    from kneefm.cache import cached_npz, content_hash

    key = "template_features_" + content_hash(dataset.subject_key(subject_id))
    return cached_npz(cache_dir, key, lambda: {"f": label_map_features(dataset, subject_id)})["f"]


def choose_template(dataset: LabelMapFolder, requested: str = "auto", cache_dir=None, n_jobs: int = 1) -> str:
    """The configured template id, or the training subject closest to the median (see module doc).

    ``cache_dir``: where the per-subject features are cached (None: recompute); ``n_jobs``: worker
    processes reading the label maps (:func:`kneefm.parallel.parallel_map`)."""
    train = dataset.split_ids("train")
    if requested != "auto":
        if requested not in dataset.ids:
            raise KneeFMError(f"template {requested!r} is not a subject of the dataset", path=dataset.root)
        return requested
    if not train:
        raise KneeFMError("the dataset has no training subjects to take a template from", path=dataset.root)
    from pathlib import Path

    cache = Path(cache_dir) / "template" if cache_dir else None
    from kneefm.parallel import parallel_map
    from kneefm.progress import progress

    tasks = ((dataset, sid, cache) for sid in train)
    feats = np.stack(list(progress(parallel_map(cached_label_map_features, tasks, n_jobs),
                                   "template: label-map features", total=len(train))))
    keep = np.all(np.isfinite(feats), axis=0)
    feats = feats[:, keep]
    z = (feats - feats.mean(0)) / np.maximum(feats.std(0), 1e-12)
    dist = np.linalg.norm(z - np.median(z, axis=0), axis=1)
    return train[int(np.argmin(dist))]
