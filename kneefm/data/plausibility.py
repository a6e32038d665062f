"""Is a structure's mask a plausible knee structure? Bounding-box extent and volume checks.

A mask can be read, labelled and meshed and still not be a knee structure: a label map one
slice thick (a 2-D export, a wrong reshape) gives a sheet of voxels that meshes to a flat double
layer; wrong voxel-size units in the header (metres or centimetres for millimetres, or the
reverse) scale every volume by 10^-9 .. 10^9; a label mapping (``data.labels``) that does not
match the dataset's protocol puts a bone where a cartilage is expected. Each of these would join
the shape model silently. Two checks, applied to every mask kneefm meshes
(:meth:`kneefm.data.folder.LabelMapFolder.structure_mask`) and, up front, to every label map
(:meth:`~kneefm.data.folder.LabelMapFolder.check_structures`):

* **extent**: the structure's bounding box spans at least :data:`MIN_EXTENT_VOXELS` voxels along
  every array axis. Marching cubes needs voxels on both sides of a surface to place it; with one
  or two voxels along an axis the "surface" is the voxel grid itself, not anatomy. Whole-image
  shapes under this limit are refused when the file is read (:mod:`kneefm.data.io`).
* **volume** (voxel count x ``|det(affine[:3, :3])|``, mm^3) lies in the structure's range of
  :data:`VOLUME_BOUNDS_MM3`. The ranges are deliberately generous (a factor of 3-10 beyond adult
  anatomy on each side): they are meant to catch unit and mapping errors, which are off by
  orders of magnitude, and must never reject a real knee, a severely degenerated one included.
"""

from __future__ import annotations

import numpy as np

from kneefm.errors import KneeFMError
from kneefm.structures import STRUCTURE_NAMES, STRUCTURES

MIN_EXTENT_VOXELS = 3
"""Fewest voxels a structure (and a whole image) may span along any array axis."""

VOLUME_BOUNDS_MM3: dict[str, tuple[float, float]] = {
    # Bones are cut by the field of view, so their volume depends on the scan as much as on the
    # knee: an adult distal femur or proximal tibia inside a 100-160 mm knee field of view is
    # ~60-300 mL (the phantom: 65-185 mL), a whole adult femur ~0.3-0.7 L. 10 mL is less than the condyles alone;
    # 1.5 L is more than a whole femur or tibia.
    "FB": (10_000.0, 1_500_000.0),
    "TB": (10_000.0, 1_500_000.0),
    # Femoral cartilage of an adult knee is ~5-20 mL (women ~7-9, men ~10-13 mL on MRI; the
    # phantom: 10-20 mL). 1 mL allows a small, severely degenerated knee; 60 mL is 3x the largest.
    "FC": (1_000.0, 60_000.0),
    # Each tibial plate is ~1-3 mL in adults (medial ~1.3-1.8, lateral ~1.6-2.3 mL; the phantom,
    # 60 subjects with pathology and realistic plate variation: 0.4-2.1 mL, its simulated
    # automatic segmentations down to 0.26 mL). 0.1 mL allows a largely denuded plate (KL 4);
    # 15 mL is 5x the largest.
    "TCM": (100.0, 15_000.0),
    "TCL": (100.0, 15_000.0),
}
"""Plausible volume (mm^3) of each structure: (lowest, highest)."""

assert set(VOLUME_BOUNDS_MM3) == set(STRUCTURES), "a volume range for every structure"


def voxel_volume_mm3(affine: np.ndarray) -> float:
    """Volume of one voxel (mm^3): ``|det|`` of the affine's linear part (oblique grids too)."""
    return float(abs(np.linalg.det(np.asarray(affine, dtype=np.float64)[:3, :3])))


def mask_extent(mask: np.ndarray) -> tuple[int, ...]:
    """Bounding-box size (voxels) of a boolean mask along each array axis; zeros if it is empty."""
    from scipy import ndimage

    boxes = ndimage.find_objects(np.asarray(mask, dtype=np.uint8))
    return tuple(s.stop - s.start for s in boxes[0]) if boxes else (0,) * mask.ndim


def label_statistics(labels: np.ndarray) -> dict[int, tuple[int, tuple[int, ...]]]:
    """Voxel count and bounding-box extent of every non-zero label, in one pass over the map.

    ``labels``: non-negative integers (as :func:`kneefm.data.io.read_label_map` returns).
    Returns ``{label: (n_voxels, extent)}``.
    """
    from scipy import ndimage

    labels = np.asarray(labels)
    if labels.dtype.kind == "u" and labels.dtype.itemsize <= 2 and labels.size:
        # one counting pass instead of np.unique's sort (same values and counts): uint8 / uint16
        # maps have at most 65536 distinct values
        counts = np.bincount(labels.ravel())
        values = np.flatnonzero(counts)
        counts = counts[values]
    else:
        values, counts = np.unique(labels, return_counts=True)
    boxes = ndimage.find_objects(labels)
    return {int(v): (int(c), tuple(s.stop - s.start for s in boxes[v - 1]))
            for v, c in zip(values, counts) if v > 0}


def _mm3(volume: float) -> str:
    return f"{volume:,.0f}" if volume >= 10 else f"{volume:.3g}"


def structure_problem(structure: str, n_voxels: int, extent: tuple[int, ...], voxel_mm3: float) -> str | None:
    """Why a structure of ``n_voxels`` voxels spanning ``extent`` is implausible, or ``None``.

    The text names the measured value and the bound it breaks (see the module docstring).
    """
    thin = [axis for axis, e in enumerate(extent) if e < MIN_EXTENT_VOXELS]
    if thin:
        return (f"the structure spans only {extent[thin[0]]} voxel(s) along array axis {thin[0]} (bounding box "
                f"{' x '.join(map(str, extent))} voxels; at least {MIN_EXTENT_VOXELS} are needed along every "
                "axis): a single slice or sheet of voxels is not a 3-D structure")
    low, high = VOLUME_BOUNDS_MM3[structure]
    volume = n_voxels * voxel_mm3
    if not low <= volume <= high:
        return (f"volume {_mm3(volume)} mm^3 ({n_voxels:,} voxels of {voxel_mm3:.4g} mm^3) is outside the plausible "
                f"range {_mm3(low)} - {_mm3(high)} mm^3 for the {STRUCTURE_NAMES[structure]}: check the label "
                "mapping (data.labels) and the units of the voxel size in the file's header")
    return None


def check_structure_mask(mask: np.ndarray, affine: np.ndarray, structure: str, path: str = "") -> None:
    """Raise :class:`KneeFMError` (naming ``path`` and ``structure``) if the mask is implausible."""
    problem = structure_problem(structure, int(np.count_nonzero(mask)), mask_extent(mask), voxel_volume_mm3(affine))
    if problem is not None:
        raise KneeFMError(problem, path=path or None, structure=structure)
