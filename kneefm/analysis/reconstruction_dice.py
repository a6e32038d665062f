"""Dice of a shape-model reconstruction against a subject's ground-truth label map (paper Fig. 7).

A reconstruction lives in the model (GPA) frame. The subject's alignment maps its world points
``X`` to that frame by ``aligned = s X R^T + t``; the inverse, ``X = (aligned - t) R / s``, takes
the reconstruction back to the subject's world mm. Each structure's reconstructed vertices with
the template's faces form a closed mesh, voxelised on the subject's own image grid (shape and
affine of its label map) by :func:`kneefm.evaluation.voxelize_structures` (overlaps go to the
smaller structure, as in the paper), and compared with the structure's ground-truth mask by
Dice, ``2 |A n B| / (|A| + |B|)``. A structure cut to the images' common field of view
(``shape.common_fov_margin_mm``: an open surface) is voxelised capped and compared on the inner
side of its cuts only (each boundary loop's least-squares plane,
:func:`kneefm.evaluation.voxelize.inside_cuts`): the shaft beyond the cut is not the model's.

Cost. Both masks are empty outside the box that holds the reconstruction's voxels
(:func:`kneefm.evaluation.voxelize.voxelize_structures_cropped`) and the ground truth's
bounding box, so Dice is counted on that box alone — the same counts, hence the same value, as
on the whole grid. The ground-truth masks and their box (:class:`TruthMasks`) are read once per
subject and shared by the reconstructions of every model.

Shapes:
    aligned {S: (n_S, 3)}, faces {S: (F_S, 3)}, rotation (3, 3), translation (3,) -> {S: float}.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from kneefm.evaluation import dice
from kneefm.evaluation.grid import bounding_box
from kneefm.evaluation.voxelize import inside_cuts, voxelize_structures_cropped


@dataclass
class TruthMasks:
    """A subject's ground-truth masks ``{S: bool (X, Y, Z)}`` and the box holding all of them
    (slices; ``None`` when every mask is empty)."""

    masks: dict[str, np.ndarray]
    box: tuple[slice, ...] | None

    @classmethod
    def read(cls, label_map, dataset, structures) -> "TruthMasks":
        """``dataset.structure_mask(label_map, S)`` for each structure, and their common box."""
        masks = {s: dataset.structure_mask(label_map, s) for s in structures}
        boxes = [b for b in (bounding_box(m) for m in masks.values()) if b is not None]
        return cls(masks, _union(boxes))


def _union(boxes: list[tuple[slice, ...]]) -> tuple[slice, ...] | None:
    """The smallest box (slices) holding every box in ``boxes``; None for none."""
    if not boxes:
        return None
    return tuple(slice(min(b[d].start for b in boxes), max(b[d].stop for b in boxes)) for d in range(3))


def to_world(aligned: np.ndarray, rotation: np.ndarray, translation: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Invert ``aligned = s X R^T + t``: ``X = (aligned - t) R / s``. Shapes: (n, 3) -> (n, 3)."""
    return (np.asarray(aligned, dtype=np.float64) - translation) @ np.asarray(rotation) / float(scale)


def reconstruction_dice(aligned: Mapping[str, np.ndarray], faces: Mapping[str, np.ndarray], rotation: np.ndarray,
                        translation: np.ndarray, scale: float, label_map, dataset,
                        truth: TruthMasks | None = None) -> dict[str, float]:
    """Dice per structure of the voxelised reconstruction on the subject's grid (module docstring).

    ``label_map`` is the subject's :class:`kneefm.data.io.LabelMap`; ``dataset`` provides
    ``structure_mask(label_map, S)`` (e.g. :class:`kneefm.data.folder.LabelMapFolder`);
    ``truth`` (optional) holds those masks already read (:meth:`TruthMasks.read`).
    """
    meshes = {s: (to_world(aligned[s], rotation, translation, scale), faces[s]) for s in aligned}
    paint = {s: k + 1 for k, s in enumerate(meshes)}  # internal values; the overlap rule is by voxel count
    if truth is None:
        truth = TruthMasks.read(label_map, dataset, meshes)
    lo, rec = voxelize_structures_cropped(meshes, label_map.labels.shape, label_map.affine, paint)
    boxes = [] if truth.box is None else [truth.box]
    if rec.size:
        boxes.append(tuple(slice(int(a), int(a) + n) for a, n in zip(lo, rec.shape)))
    box = _union(boxes) or (slice(0, 0),) * 3
    volume = np.zeros(tuple(s.stop - s.start for s in box), dtype=np.uint8)   # the reconstruction on `box`
    if rec.size:
        volume[tuple(slice(int(a) - s.start, int(a) - s.start + n) for a, s, n in zip(lo, box, rec.shape))] = rec
    scores = {}
    for s, (verts, f) in meshes.items():
        rec_s, truth_s = volume == paint[s], truth.masks[s][box]
        inside = inside_cuts(verts, f, label_map.affine, box)
        if inside is not None:                # an open surface: Dice on this side of its cuts only
            rec_s, truth_s = rec_s & inside, truth_s & inside
        scores[s] = dice(rec_s, truth_s)
    return scores

