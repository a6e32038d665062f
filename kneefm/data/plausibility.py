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

**Overriding the bounds** (``data.plausibility``; :class:`Plausibility`). The defaults are made for
adult human knees in a clinical field of view. Data that are meant to lie outside them (children,
animals, a high-resolution phantom, a field of view cut very short or very long) set their own::

    data:
      plausibility:
        volume_mm3: {FB: null, TB: null, FC: null, TCM: [50, 20000], TCL: false}
        min_extent_voxels: null

* ``volume_mm3.<S>``: ``[lo, hi]`` (mm^3, both positive and finite, ``lo < hi``) replaces the
  structure's range, wider or narrower; ``null`` (or leaving ``S`` out) keeps its default range;
  ``false`` (or ``off``) turns its volume check off.
* ``min_extent_voxels``: an integer >= 1 (1 turns the extent check off); ``null`` keeps
  :data:`MIN_EXTENT_VOXELS`. The file-level check of :mod:`kneefm.data.io` (a whole image needs
  :data:`MIN_EXTENT_VOXELS` voxels along every axis to be a 3-D image) is not affected.

On the command line: ``'data.plausibility.volume_mm3.TCM=[50,20000]'``,
``data.plausibility.volume_mm3.TCL=false``, ``data.plausibility.min_extent_voxels=5``. Without the
option (or with every entry ``null``) every check is exactly the default one. A bad value is a
:class:`KneeFMError` naming the option (:meth:`Plausibility.from_config`; ``train.py`` checks it
before any work, :mod:`kneefm.runs.config_schema`). The same bounds apply to the label maps
(:class:`~kneefm.data.folder.LabelMapFolder`, every layout) and to the volume a mesh encloses
(:class:`~kneefm.data.meshes.MeshFolder`), and every error for an implausible structure names the
setting that would accept it.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from numbers import Real

import numpy as np

from kneefm.errors import KneeFMError
from kneefm.structures import STRUCTURE_NAMES, STRUCTURES

log = logging.getLogger(__name__)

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

OPTION = "data.plausibility"
"""The config option that overrides the bounds (module docstring)."""

SPEC_KEYS = ("volume_mm3", "min_extent_voxels")
"""The keys of ``data.plausibility``."""

VOLUME_OFF = (False, "off")
"""Values of ``data.plausibility.volume_mm3.<S>`` that turn the structure's volume check off
(``off`` as a YAML value is read as ``false``; on the command line it stays the word)."""

SPEC_EXPECTED = f"a mapping with the keys {' | '.join(SPEC_KEYS)}, or null (the defaults)"
VOLUMES_EXPECTED = (f"a mapping of structures ({' | '.join(STRUCTURES)}) to volume ranges, or null (the default "
                    "ranges)")
VOLUME_RANGE_EXPECTED = ("[lo, hi] in mm^3 with 0 < lo < hi, both finite; null (the default range); or false / off "
                         "(no volume check)")
MIN_EXTENT_EXPECTED = f"an integer >= 1, or null (the default, {MIN_EXTENT_VOXELS})"


def _is_number(value) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


def _is_off(value) -> bool:
    return value is False or (isinstance(value, str) and value.strip().lower() == "off")


def _mapping_problem(value, allowed, unknown_text: str) -> str | None:
    """Why ``value`` is neither ``None`` nor a mapping with keys among ``allowed``, or ``None``."""
    if value is None:
        return None
    if not isinstance(value, Mapping):
        return "is not a mapping"
    unknown = [str(k) for k in value if k not in allowed]
    return f"{unknown_text} {', '.join(unknown)}" if unknown else None


def spec_problem(value) -> str | None:
    """Why ``value`` is no ``data.plausibility`` node (keys only; their values are checked on
    their own), or ``None``."""
    return _mapping_problem(value, SPEC_KEYS, "has unknown key(s)")


def volumes_problem(value) -> str | None:
    """Why ``value`` is no ``data.plausibility.volume_mm3`` mapping (its keys), or ``None``."""
    return _mapping_problem(value, STRUCTURES, "names unknown structure(s)")


def volume_range_problem(value) -> str | None:
    """Why ``value`` is no ``data.plausibility.volume_mm3.<S>`` (:data:`VOLUME_RANGE_EXPECTED`), or ``None``."""
    if value is None or _is_off(value):
        return None
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) != 2:
        return "is not a range [lo, hi]"
    if not all(_is_number(b) for b in value):
        return "is not a range of two numbers"
    if not all(math.isfinite(b) and b > 0 for b in value):
        return "is out of range (both bounds must be positive and finite)"
    if not value[0] < value[1]:
        return "is not a range (lo must be below hi)"
    return None


def min_extent_problem(value) -> str | None:
    """Why ``value`` is no ``data.plausibility.min_extent_voxels`` (:data:`MIN_EXTENT_EXPECTED`), or ``None``."""
    if value is None:
        return None
    if not _is_number(value) or not math.isfinite(value) or not float(value).is_integer():
        return "is not an integer"
    return "is out of range" if value < 1 else None


def _shown(value) -> str:
    """A config value as it is written on the command line (``null``, ``false``, ``[a, b]``)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k}: {_shown(v)}" for k, v in value.items()) + "}"
    if isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        return "[" + ", ".join(_shown(v) for v in value) + "]"
    return str(value)


def _check(name: str, value, problem, expected: str) -> None:
    text = problem(value)
    if text is not None:
        raise KneeFMError(f"{name}={_shown(value)} {text}: expected {expected}")


@dataclass(frozen=True)
class Plausibility:
    """The bounds the checks apply (module docstring): per structure its volume range in mm^3
    (``(lowest, highest)``, or ``None``: no volume check), and the fewest voxels a structure spans
    along every array axis. ``Plausibility()`` is the default (:data:`VOLUME_BOUNDS_MM3`,
    :data:`MIN_EXTENT_VOXELS`); :meth:`from_config` reads ``data.plausibility``."""

    volume_mm3: dict[str, tuple[float, float] | None] = field(default_factory=lambda: dict(VOLUME_BOUNDS_MM3))
    min_extent_voxels: int = MIN_EXTENT_VOXELS

    @classmethod
    def from_config(cls, spec=None, option: str = OPTION) -> Plausibility:
        """The bounds of a ``data.plausibility`` node (a mapping, or ``None``; a :class:`Plausibility`
        is returned as it is): every structure or key not given, or given as null, keeps its default.
        A bad value raises one :class:`KneeFMError` naming ``option``'s key, the value and what is
        allowed, e.g. ``data.plausibility.volume_mm3.FC=[5, 1] is not a range (lo must be below hi): ...``."""
        if isinstance(spec, Plausibility):
            return spec
        _check(option, spec, spec_problem, SPEC_EXPECTED)
        spec = spec or {}
        volumes = spec.get("volume_mm3")
        _check(f"{option}.volume_mm3", volumes, volumes_problem, VOLUMES_EXPECTED)
        table = dict(VOLUME_BOUNDS_MM3)
        for structure, value in (volumes or {}).items():
            _check(f"{option}.volume_mm3.{structure}", value, volume_range_problem, VOLUME_RANGE_EXPECTED)
            if value is not None:
                table[structure] = None if _is_off(value) else (float(value[0]), float(value[1]))
        extent = spec.get("min_extent_voxels")
        _check(f"{option}.min_extent_voxels", extent, min_extent_problem, MIN_EXTENT_EXPECTED)
        return cls(table, MIN_EXTENT_VOXELS if extent is None else int(extent))

    def changes(self) -> list[str]:
        """What differs from the defaults, one phrase each (empty for the defaults), for the log."""
        out = []
        for s in STRUCTURES:
            bounds, default = self.volume_mm3[s], VOLUME_BOUNDS_MM3[s]
            if bounds != default:
                now = "no volume check" if bounds is None else f"volume {_mm3(bounds[0])} - {_mm3(bounds[1])} mm^3"
                out.append(f"{s}: {now} (default {_mm3(default[0])} - {_mm3(default[1])})")
        if self.min_extent_voxels != MIN_EXTENT_VOXELS:
            out.append(f"min_extent_voxels: {self.min_extent_voxels} (default {MIN_EXTENT_VOXELS})")
        return out

    def log_changes(self, where: str) -> None:
        """Log (info) the bounds that differ from the defaults, if any: a run says that it loosened
        or tightened its input checks."""
        changes = self.changes()
        if changes:
            log.info("%s: plausibility bounds set by %s: %s", where, OPTION, "; ".join(changes))


DEFAULT_PLAUSIBILITY = Plausibility()
"""The default bounds (:data:`VOLUME_BOUNDS_MM3`, :data:`MIN_EXTENT_VOXELS`)."""


def volume_hint(structure: str) -> str:
    """The end of every message about an implausible volume: the setting that would accept it."""
    return (f"; if your data are meant to be like this (a child's or an animal's knee, another field of view), set "
            f"the range with {OPTION}.volume_mm3.{structure}=[lo,hi] (or turn the check off with "
            f"{OPTION}.volume_mm3.{structure}=false)")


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


def structure_problem(structure: str, n_voxels: int, extent: tuple[int, ...], voxel_mm3: float,
                      plausibility: Plausibility = DEFAULT_PLAUSIBILITY) -> str | None:
    """Why a structure of ``n_voxels`` voxels spanning ``extent`` is implausible under
    ``plausibility`` (default: the module's bounds), or ``None``.

    The text names the measured value, the bound it breaks and the setting that would accept it
    (see the module docstring).
    """
    min_extent = plausibility.min_extent_voxels
    thin = [axis for axis, e in enumerate(extent) if e < min_extent]
    if thin:
        return (f"the structure spans only {extent[thin[0]]} voxel(s) along array axis {thin[0]} (bounding box "
                f"{' x '.join(map(str, extent))} voxels; at least {min_extent} are needed along every "
                "axis): a single slice or sheet of voxels is not a 3-D structure; if your structures are meant to "
                f"be this thin, lower {OPTION}.min_extent_voxels")
    bounds = plausibility.volume_mm3[structure]
    if bounds is None:
        return None
    low, high = bounds
    volume = n_voxels * voxel_mm3
    if not low <= volume <= high:
        return (f"volume {_mm3(volume)} mm^3 ({n_voxels:,} voxels of {voxel_mm3:.4g} mm^3) is outside the plausible "
                f"range {_mm3(low)} - {_mm3(high)} mm^3 for the {STRUCTURE_NAMES[structure]}: check the label "
                "mapping (data.labels) and the units of the voxel size in the file's header" + volume_hint(structure))
    return None


def check_structure_mask(mask: np.ndarray, affine: np.ndarray, structure: str, path: str = "",
                         plausibility: Plausibility = DEFAULT_PLAUSIBILITY) -> None:
    """Raise :class:`KneeFMError` (naming ``path`` and ``structure``) if the mask is implausible
    under ``plausibility`` (default: the module's bounds)."""
    problem = structure_problem(structure, int(np.count_nonzero(mask)), mask_extent(mask), voxel_volume_mm3(affine),
                                plausibility)
    if problem is not None:
        raise KneeFMError(problem, path=path or None, structure=structure)
