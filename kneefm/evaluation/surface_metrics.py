"""Surface-distance metrics of two binary masks in physical millimetres: HD, HD95, ASSD.

Conventions (stated once, used by every function here):

* **Surface of a mask** ``S(A)``: the voxels of ``A`` that are not in its erosion by the
  6-connected cross (a voxel of ``A`` with at least one face-neighbour outside ``A``; voxels on
  the image border count as surface, the world beyond the grid being empty). A single voxel
  is its own surface. Each surface voxel is represented by its centre in world mm,
  ``affine @ [i, j, k, 1]``.
* **Directed distances** ``d(A→B)``: for each surface point of ``A``, the Euclidean distance
  (mm) to the nearest surface point of ``B``, found with a KD-tree in world coordinates, so any
  affine (rotated, sheared, anisotropic) is exact. Identical masks give all zeros.
* **Hausdorff distance** ``HD = max(max d(A→B), max d(B→A))``.
* **HD95** ``= max(P95 d(A→B), P95 d(B→A))``: the larger of the two *directed* 95th
  percentiles (numpy's linear interpolation between order statistics), not the percentile of
  the pooled distances.
* **ASSD** (average symmetric surface distance) ``= (Σ d(A→B) + Σ d(B→A)) / (|S(A)| + |S(B)|)``:
  the mean of all directed distances pooled from both directions (not a mean of maxima).
* **Empty masks**: two empty masks agree (every distance 0.0). If exactly one is empty the
  distances are undefined: every metric is ``inf`` and an :class:`EmptyMaskWarning` is issued
  (turn it into an error with ``warnings.simplefilter("error", EmptyMaskWarning)``).
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from kneefm.errors import KneeFMError
from kneefm.evaluation.grid import bounding_box, check_mask, resolve_affine, voxel_to_world

_CROSS = ndimage.generate_binary_structure(3, 1)


class EmptyMaskWarning(RuntimeWarning):
    """Exactly one of two compared masks is empty, so surface distances are infinite."""


def surface_voxels(mask) -> np.ndarray:
    """Surface voxels: ``mask`` minus its 6-connected erosion (border voxels count as surface).

    Shapes:
        mask bool ``(X, Y, Z)``; returns bool ``(X, Y, Z)``.
    """
    m = check_mask(mask, "mask")
    out = np.zeros_like(m)
    box = bounding_box(m, pad=1)
    if box is None:
        return out
    sub = m[box]
    out[box] = sub & ~ndimage.binary_erosion(sub, structure=_CROSS, border_value=0)
    return out


def surface_points(mask, affine=None, *, spacing=None) -> np.ndarray:
    """World coordinates (mm) of the centres of the surface voxels of ``mask``.

    Shapes:
        mask bool ``(X, Y, Z)``, affine ``(4, 4)``; returns float64 ``(m, 3)``.
    """
    a = resolve_affine(affine, spacing)
    return voxel_to_world(np.argwhere(surface_voxels(mask)), a)


def directed_surface_distances(a, b, affine=None, *, spacing=None) -> tuple[np.ndarray, np.ndarray]:
    """Distances ``d(A→B)`` and ``d(B→A)`` (mm) between the surfaces of two masks.

    ``d(A→B)[p]`` is the distance from the ``p``-th surface point of ``A`` to the nearest
    surface point of ``B`` (see the module docstring). Raises ``KneeFMError`` if either mask is
    empty — callers that must handle that case use :func:`surface_distance_metrics`.

    Shapes:
        a, b bool ``(X, Y, Z)``; returns float64 ``(|S(A)|,)`` and ``(|S(B)|,)``.
    """
    a = check_mask(a, "mask a")
    b = check_mask(b, "mask b", a.shape)
    aff = resolve_affine(affine, spacing)
    pa, pb = surface_points(a, aff), surface_points(b, aff)
    if len(pa) == 0 or len(pb) == 0:
        raise KneeFMError("surface distances need two non-empty masks "
                          f"(|A| = {int(a.sum())}, |B| = {int(b.sum())})")
    d_ab = cKDTree(pb).query(pa, k=1, workers=-1)[0]
    d_ba = cKDTree(pa).query(pb, k=1, workers=-1)[0]
    return d_ab, d_ba


@dataclass(frozen=True)
class SurfaceDistances:
    """Surface-distance summary of two masks, in mm (see the module docstring).

    ``mean_ab`` / ``mean_ba`` are the directed mean distances ``mean d(A→B)`` / ``mean d(B→A)``.
    """

    hausdorff: float
    hd95: float
    assd: float
    mean_ab: float
    mean_ba: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def surface_distance_metrics(a, b, affine=None, *, spacing=None,
                             percentile: float = 95.0) -> SurfaceDistances:
    """HD, HD``percentile`` (default 95), ASSD and directed means of two masks, in mm.

    Empty masks follow the module's convention (both empty: zeros; one empty: ``inf`` and an
    :class:`EmptyMaskWarning`).

    Shapes:
        a, b bool ``(X, Y, Z)``, equal shapes; affine ``(4, 4)`` or spacing ``(3,)``.
    """
    if not 0.0 <= percentile <= 100.0:
        raise KneeFMError(f"percentile must lie in [0, 100], got {percentile}")
    a = check_mask(a, "mask a")
    b = check_mask(b, "mask b", a.shape)
    empty_a, empty_b = not a.any(), not b.any()
    if empty_a and empty_b:
        return SurfaceDistances(0.0, 0.0, 0.0, 0.0, 0.0)
    if empty_a or empty_b:
        warnings.warn(f"mask {'a' if empty_a else 'b'} is empty and the other is not: surface "
                      "distances are infinite", EmptyMaskWarning, stacklevel=2)
        inf = float("inf")
        return SurfaceDistances(inf, inf, inf, inf, inf)
    d_ab, d_ba = directed_surface_distances(a, b, affine, spacing=spacing)
    return SurfaceDistances(
        hausdorff=float(max(d_ab.max(), d_ba.max())),
        hd95=float(max(np.percentile(d_ab, percentile), np.percentile(d_ba, percentile))),
        assd=float((d_ab.sum() + d_ba.sum()) / (len(d_ab) + len(d_ba))),
        mean_ab=float(d_ab.mean()),
        mean_ba=float(d_ba.mean()),
    )


def hausdorff_distance(a, b, affine=None, *, spacing=None) -> float:
    """Symmetric Hausdorff distance (mm) between the surfaces of two masks (module conventions)."""
    return surface_distance_metrics(a, b, affine, spacing=spacing).hausdorff


def hd95(a, b, affine=None, *, spacing=None) -> float:
    """Larger of the two directed 95th-percentile surface distances (mm) (module conventions)."""
    return surface_distance_metrics(a, b, affine, spacing=spacing).hd95


def assd(a, b, affine=None, *, spacing=None) -> float:
    """Average symmetric surface distance (mm): mean of both directions' pooled distances."""
    return surface_distance_metrics(a, b, affine, spacing=spacing).assd


__all__ = ["EmptyMaskWarning", "SurfaceDistances", "surface_voxels", "surface_points",
           "directed_surface_distances", "surface_distance_metrics", "hausdorff_distance",
           "hd95", "assd"]
