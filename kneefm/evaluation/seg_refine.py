"""SSM-based regularisation of a segmentation (Filip et al. 2021, end of section 3).

Given an initial segmentation mask ``M_S`` of one structure and the voxelised fitted shape
model ``M_SSM`` of the same structure on the same grid, the refined mask ``M_R`` is obtained
by three steps, applied in this order, each to the result of the one before:

1. **Fill holes of M_S inside the model.** A *hole* is a background voxel of ``M_S`` that is
   enclosed by it: its 6-connected background component does not reach the image border
   (``scipy.ndimage.binary_fill_holes``; 6-connected background pairs with the 26-connected
   foreground of step 2). Optionally (``close_radius_mm > 0``) a *gap* — a background voxel
   added by a morphological closing of ``M_S`` with a ball of that radius in world mm — also
   counts, which catches through-holes (tunnels) in thin plates such as cartilage that are
   not enclosed cavities. Only holes (and gaps) lying inside ``M_SSM`` are filled.
2. **Drop components of M_S outside the model.** Each 26-connected component ``K`` is kept
   iff the fraction ``|K ∩ M_SSM| / |K|`` exceeds ``min_inside_fraction`` (default 0: a
   component is dropped iff it does not touch the model at all).
3. **Drop voxels far from the model.** Let ``d(A→B)`` be the surface distances of
   :mod:`kneefm.evaluation.surface_metrics` (surface-voxel centres, world mm). The threshold
   is ``τ = P_percentile d(M_S→M_SSM)`` (default the 95th percentile) — the distances from the
   mask's surface to the model's surface. A voxel of the mask is dropped iff it lies outside
   the model and its distance to the model exceeds ``τ``, measured to the nearest model
   surface-voxel centre (on grids with orthogonal axes this is the nearest model voxel).
   Voxels inside the model are never dropped.

The steps run on the bounding box of ``M_S ∪ M_SSM``, which gives exactly the full-grid result
at a fraction of the cost on a knee MRI grid: everything outside the box is background, so a
background voxel on the box's face reaches the image border either way (holes are the same),
components and surface voxels (the crop's outside counts as background) are the same, and a
closing never adds voxels outside the bounding box of the mask (tested against the full grid).

For a multi-label map, :func:`refine_label_map` refines each structure on its own and
reassembles the label map with the rule used for voxelised models: a voxel claimed by two
structures goes to the smaller one.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from kneefm.errors import KneeFMError
from kneefm.evaluation.grid import check_mask, resolve_affine, voxel_to_world
from kneefm.evaluation.surface_metrics import surface_points
from kneefm.evaluation.voxelize import combine_masks

_CROSS = ndimage.generate_binary_structure(3, 1)
_CUBE = ndimage.generate_binary_structure(3, 3)


@dataclass(frozen=True)
class RefinementSteps:
    """Result of :func:`refine_segmentation_steps`.

    Attributes:
        filled: voxels added in step 1 (bool ``(X, Y, Z)``).
        removed_components: voxels dropped in step 2 (bool ``(X, Y, Z)``).
        removed_far: voxels dropped in step 3 (bool ``(X, Y, Z)``).
        threshold_mm: ``τ`` of step 3 (``nan`` when nothing was left to threshold).
        n_components_removed: number of components dropped in step 2.
        refined: the final mask ``M_R`` (bool ``(X, Y, Z)``).
    """

    filled: np.ndarray
    removed_components: np.ndarray
    removed_far: np.ndarray
    threshold_mm: float
    n_components_removed: int
    refined: np.ndarray


def _ball_offsets_structure(radius_mm: float, affine: np.ndarray) -> np.ndarray:
    """Bool structuring element of the voxel offsets ``o`` with ``|A o| <= radius_mm`` (mm),
    ``A`` the affine's 3x3 part, so the ball is round in world space on any grid."""
    lin = affine[:3, :3]
    # |A o| >= sigma_min |o|, so |o_i| <= r / sigma_min bounds the offsets.
    reach = int(np.floor(radius_mm / np.linalg.svd(lin, compute_uv=False).min()))
    r = np.arange(-reach, reach + 1)
    o = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = np.linalg.norm(o @ lin.T, axis=1) <= radius_mm + 1e-9
    return inside.reshape(len(r), len(r), len(r))


def _fill_holes_inside(mask: np.ndarray, model: np.ndarray, affine: np.ndarray,
                       close_radius_mm: float) -> np.ndarray:
    """Step 1: background voxels to add (holes, optionally closing gaps, inside the model)."""
    candidates = ndimage.binary_fill_holes(mask, structure=_CROSS) & ~mask
    if close_radius_mm > 0:
        ball = _ball_offsets_structure(close_radius_mm, affine)
        pad = ball.shape[0] // 2 + 1
        closed = ndimage.binary_closing(np.pad(mask, pad), structure=ball)
        closed = closed[pad:-pad, pad:-pad, pad:-pad]
        candidates |= closed & ~mask
    return candidates & model


def _components_outside(mask: np.ndarray, model: np.ndarray,
                        min_inside_fraction: float) -> tuple[np.ndarray, int]:
    """Step 2: voxels of the 26-connected components whose inside-model fraction is too small."""
    comp, n = ndimage.label(mask, structure=_CUBE)
    if n == 0:
        return np.zeros_like(mask), 0
    size = np.bincount(comp.ravel(), minlength=n + 1)
    inside = np.bincount(comp.ravel(), weights=model.ravel(), minlength=n + 1)
    drop = np.zeros(n + 1, dtype=bool)
    drop[1:] = inside[1:] / size[1:] <= min_inside_fraction
    return drop[comp], int(drop.sum())


def _far_voxels(mask: np.ndarray, model: np.ndarray, affine: np.ndarray,
                percentile: float) -> tuple[np.ndarray, float]:
    """Step 3: mask voxels outside the model farther from it than the percentile threshold."""
    out = np.zeros_like(mask)
    if not mask.any():
        return out, float("nan")
    model_tree = cKDTree(surface_points(model, affine))
    d_surf = model_tree.query(surface_points(mask, affine), k=1, workers=-1)[0]
    tau = float(np.percentile(d_surf, percentile))
    outside = np.argwhere(mask & ~model)
    if len(outside):
        d = model_tree.query(voxel_to_world(outside, affine), k=1, workers=-1)[0]
        far = outside[d > tau]
        out[far[:, 0], far[:, 1], far[:, 2]] = True
    return out, tau


def _crop_box(occupied: np.ndarray) -> tuple[slice, ...]:
    """Slices of the bounding box of the (non-empty) bool volume ``occupied``."""
    box = []
    for axis in range(3):
        hit = np.flatnonzero(occupied.any(axis=tuple(a for a in range(3) if a != axis)))
        box.append(slice(int(hit[0]), int(hit[-1]) + 1))
    return tuple(box)


def _shifted_affine(affine: np.ndarray, origin) -> np.ndarray:
    """Affine of a crop whose voxel (0, 0, 0) is voxel ``origin`` of the full grid."""
    out = np.array(affine, dtype=np.float64)
    out[:3, 3] = affine[:3, 3] + affine[:3, :3] @ np.asarray(origin, dtype=np.float64)
    return out


def refine_segmentation_steps(initial_mask, model_mask, affine=None, *, spacing=None,
                              percentile: float = 95.0, min_inside_fraction: float = 0.0,
                              close_radius_mm: float = 0.0) -> RefinementSteps:
    """The three refinement steps of the module docstring, with what each one changed.

    Args:
        initial_mask: segmentation ``M_S`` of one structure.
        model_mask: voxelised fitted model ``M_SSM`` of the same structure (non-empty).
        affine / spacing: the grid's voxel-to-world map (mm); any affine is handled exactly.
        percentile: percentile of the mask-to-model surface distances used as ``τ`` (step 3).
        min_inside_fraction: step 2 keeps a component iff its inside-model fraction exceeds it.
        close_radius_mm: if > 0, step 1 also fills closing gaps (ball of this radius, mm).

    Shapes:
        initial_mask, model_mask bool ``(X, Y, Z)``; affine ``(4, 4)``.
    """
    mask = check_mask(initial_mask, "initial_mask")
    model = check_mask(model_mask, "model_mask", mask.shape)
    aff = resolve_affine(affine, spacing)
    if not model.any():
        raise KneeFMError("model_mask is empty: there is no fitted model to refine against")
    if not 0.0 <= percentile <= 100.0:
        raise KneeFMError(f"percentile must lie in [0, 100], got {percentile}")
    if not 0.0 <= min_inside_fraction < 1.0:
        raise KneeFMError(f"min_inside_fraction must lie in [0, 1), got {min_inside_fraction}")
    if close_radius_mm < 0 or not np.isfinite(close_radius_mm):
        raise KneeFMError(f"close_radius_mm must be a finite number >= 0, got {close_radius_mm}")

    box = _crop_box(mask | model)
    crop_mask, crop_model = mask[box], model[box]
    crop_aff = _shifted_affine(aff, [b.start for b in box])
    filled = _fill_holes_inside(crop_mask, crop_model, crop_aff, close_radius_mm)
    m1 = crop_mask | filled
    removed_comp, n_removed = _components_outside(m1, crop_model, min_inside_fraction)
    m2 = m1 & ~removed_comp
    removed_far, tau = _far_voxels(m2, crop_model, crop_aff, percentile)

    def full(part: np.ndarray) -> np.ndarray:
        out = np.zeros(mask.shape, dtype=bool)
        out[box] = part
        return out

    return RefinementSteps(filled=full(filled), removed_components=full(removed_comp),
                           removed_far=full(removed_far), threshold_mm=tau,
                           n_components_removed=n_removed, refined=full(m2 & ~removed_far))


def refine_segmentation(initial_mask, model_mask, affine=None, *, spacing=None,
                        percentile: float = 95.0, min_inside_fraction: float = 0.0,
                        close_radius_mm: float = 0.0) -> np.ndarray:
    """Refined mask ``M_R`` of one structure (see :func:`refine_segmentation_steps`).

    Shapes:
        initial_mask, model_mask bool ``(X, Y, Z)``; returns bool ``(X, Y, Z)``.
    """
    return refine_segmentation_steps(
        initial_mask, model_mask, affine, spacing=spacing, percentile=percentile,
        min_inside_fraction=min_inside_fraction, close_radius_mm=close_radius_mm).refined


def refine_label_map(initial_labels, model_labels, affine=None, labels: Mapping[str, int] | None = None,
                     *, spacing=None, percentile: float = 95.0, min_inside_fraction: float = 0.0,
                     close_radius_mm: float = 0.0) -> np.ndarray:
    """Refine every structure of a label map against the voxelised fitted models.

    Each structure ``s`` is refined with ``initial_labels == labels[s]`` against
    ``model_labels == labels[s]``; the refined masks are reassembled with
    :func:`kneefm.evaluation.voxelize.combine_masks` (contested voxels go to the smaller
    structure). Label values not listed in ``labels`` are not carried over. A structure whose
    model is empty is left as segmented, with a ``RuntimeWarning``.

    Shapes:
        initial_labels, model_labels integer ``(X, Y, Z)``; returns uint8 ``(X, Y, Z)``.
    """
    if labels is None:
        from kneefm.structures import DEFAULT_LABELS
        labels = DEFAULT_LABELS
    init, model = np.asarray(initial_labels), np.asarray(model_labels)
    if init.ndim != 3 or init.shape != model.shape:
        raise KneeFMError(f"label maps must be 3-D with equal shapes, got {init.shape} and "
                          f"{model.shape}")
    aff = resolve_affine(affine, spacing)
    refined = {}
    for name, value in labels.items():
        m_s, m_ssm = init == value, model == value
        if not m_ssm.any():
            if m_s.any():
                warnings.warn(f"structure {name}: fitted model is empty; left as segmented",
                              RuntimeWarning, stacklevel=2)
            refined[name] = m_s
            continue
        refined[name] = refine_segmentation(m_s, m_ssm, aff, percentile=percentile,
                                            min_inside_fraction=min_inside_fraction,
                                            close_radius_mm=close_radius_mm)
    return combine_masks(refined, labels)


__all__ = ["RefinementSteps", "refine_segmentation", "refine_segmentation_steps",
           "refine_label_map"]
