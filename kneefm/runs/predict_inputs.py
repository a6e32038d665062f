"""A new subject's label map as a trained model sees it, and the model's results back in the subject's terms.

``predict.py`` applies a model built from one kind of knee, in one label convention, to label maps
that may differ in both. :func:`prepare_input` bridges them before any fitting, and
:class:`PredictInput` maps the results back:

- **Knee side.** A model holds right knees when its run mirrored left ones
  (``data.mirror_left=true``), else knees of the run's ``data.knee_side``. An input of the other
  side is mirrored onto the model's side: the affine becomes ``diag(-1, 1, 1, 1) @ A`` (reflection
  of world x; the voxel array is untouched, :mod:`kneefm.data.sides`). Results computed in that
  mirrored frame go back by the same reflection: meshes ``x -> -x`` with the face order reversed
  (normals stay outward); label volumes need nothing, as every voxel keeps its index.
- **One tibial-cartilage label** (``split_tibial_cartilage``, e.g. OAI-ZIB's 4): split into the
  medial and lateral plates (:func:`kneefm.data.folder.split_tibial_cartilage`, with the side the
  input has after any mirroring) and given the model's TCM / TCL values; when the run's labels have
  no TCM / TCL values (it split them too), two values the input does not use stand in.
  :meth:`PredictInput.output_labels` writes both plates back as the one tibial label, so every
  written label map keeps the input's convention.

Shapes: labels (X, Y, Z) int; affine (4, 4); points (n, 3) mm; faces (f, 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kneefm.data.folder import split_tibial_cartilage
from kneefm.data.io import LabelMap
from kneefm.data.sides import mirror_affine, mirror_mesh, parse_side
from kneefm.errors import KneeFMError

PLATES = ("TCM", "TCL")


@dataclass
class PredictInput:
    """One input label map prepared for the model (module docstring).

    Attributes:
        labels, affine: what the model is fitted to (plates split, mirrored when ``mirrored``);
        original: the label map as read; side: the input's knee side as scanned;
        split_label: the tibial-cartilage label that was split (``None``: none);
        plate_values: ``{"TCM": v, "TCL": v}`` the split plates carry in ``labels``.
    """

    labels: np.ndarray
    affine: np.ndarray
    original: LabelMap
    side: str
    mirrored: bool
    split_label: int | None = None
    plate_values: dict[str, int] | None = None

    def output_points(self, points: np.ndarray) -> np.ndarray:
        """Points of the model's frame in the input's world frame (reflected back when mirrored)."""
        points = np.asarray(points, dtype=np.float64)
        return points * np.array([-1.0, 1.0, 1.0]) if self.mirrored else points

    def output_mesh(self, points: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A mesh of the model's frame in the input's world frame (faces reversed when reflected)."""
        return mirror_mesh(points, faces) if self.mirrored else (np.asarray(points, np.float64), faces)

    def output_labels(self, labels: np.ndarray) -> np.ndarray:
        """A label volume in the input's convention: split plates back to the one tibial label."""
        if self.split_label is None:
            return labels
        out = np.asarray(labels).copy()
        for value in self.plate_values.values():
            out[out == value] = self.split_label
        return out


def model_side(run_data) -> str:
    """The knee side a run's model holds (module docstring)."""
    if run_data.get("mirror_left"):
        return "right"
    return parse_side(run_data.get("knee_side") or "right")


def plate_values(values: dict[str, int], split_label: int, used: np.ndarray) -> dict[str, int]:
    """Values for the split plates: the model's TCM / TCL labels, else values the input does not use."""
    if all(p in values for p in PLATES):
        return {p: int(values[p]) for p in PLATES}
    taken = {int(v) for v in values.values()} | {int(v) for v in used} | {int(split_label)}
    free = [v for v in range(1, 256) if v not in taken]
    if len(free) < 2:
        raise KneeFMError("no free label values left to hold the split tibial plates")
    return dict(zip(PLATES, free[:2]))


def prepare_input(label_map: LabelMap, values: dict[str, int], structures, side: str, target_side: str,
                  split_label: int | None) -> tuple[PredictInput, dict[str, int]]:
    """The input as the model sees it and the model's label values for it (module docstring).

    ``values``: ``{structure: label}`` of the model's ``structures`` (without TCM / TCL when they
    are split from ``split_label``). Returns ``(input, values)``, ``values`` completed with the
    plates' values.
    """
    side, target_side = parse_side(side, path=label_map.path), parse_side(target_side)
    mirrored = side != target_side
    affine = mirror_affine(label_map.affine) if mirrored else np.asarray(label_map.affine, np.float64)
    labels = np.asarray(label_map.labels)
    if split_label is None or not any(p in structures for p in PLATES):
        return PredictInput(labels, affine, label_map, side, mirrored), values
    split_label = int(split_label)
    if not np.any(labels == split_label):
        raise KneeFMError(f"the tibial-cartilage label {split_label} (predict.split_tibial_cartilage) is absent",
                          path=label_map.path, structure="TCM/TCL")
    plates = split_tibial_cartilage(LabelMap(labels, affine, label_map.path), split_label, target_side)
    codes = plate_values(values, split_label, np.unique(labels))
    labels = labels.copy()
    for name, mask in plates.items():
        labels[mask] = codes[name]
    values = {s: (codes[s] if s in codes else values[s]) for s in structures}
    return PredictInput(labels, affine, label_map, side, mirrored, split_label, codes), values
