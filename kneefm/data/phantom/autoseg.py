"""Simulated automatic segmentation: the true label map with realistic, seeded errors.

The errors are steps of an :class:`~.autoseg_model.AutosegErrorModel` (a preset name or a model;
each step can be switched on or off). All sizes in mm, converted with the voxel spacing.

The phantom's original steps, in order, sharing the caller's random stream (preset ``"under"``:
the phantom before the error model existed, bit for bit):

1. boundary noise: a smooth random field ``n`` (Gaussian noise on a ~5 mm lattice,
   trilinearly upsampled); boundary voxels of each structure are removed where
   ``n < -tau`` and the background voxels just outside are added where ``n > tau``;
2. label confusion: per cartilage with probability 0.6, a ball (r 3-5 mm) on its bone interface
   takes the bone's label;
3. missing part: a ball (r 5-8 mm) of one cartilage is cleared;
4. holes: 1-2 small balls per structure (bones r 2-3.5 mm, cartilage r 1-1.8 mm) are cleared;
5. protrusions: 1-2 balls (r 3-5 mm) centred on a bone boundary paint background as bone;
6. spurious islands: 2-4 small blobs (r 1.5-3 mm) of random structure labels in the
   background, 4-10 mm off a surface and not touching it.

Then the failure modes of real automatic segmentations (preset ``"realistic"``; each with a
random stream of its own, so that switching one on or off changes no other;
:mod:`.autoseg_modes`, ``docs/phantom_autoseg.md``): over-segmentation next to the tibial plates,
a medial-lateral plate merge, cartilage islands, and lost edge slices / a cropped field of view.

Shapes:
    labels: (X, Y, Z) uint8 in, (X, Y, Z) uint8 out; spacing: (3,) mm.
"""

from __future__ import annotations

import numpy as np

from kneefm.errors import KneeFMError
from kneefm.structures import DEFAULT_LABELS

from .autoseg_model import (AUTOSEG_PRESETS, OWN_STREAM_MODES, AutosegErrorModel, BoundaryNoise, Holes,
                            LabelConfusion, MissingPart, Protrusions, SpuriousIslands, resolve_error_model)
from .autoseg_modes import STEPS, paint_islands
from .rasterize import interpolation_matrix, upsample
from .voxel_ops import ball, box_origin, crop_box, cube_dilate, cube_erode, random_voxel

_BONE_OF = {DEFAULT_LABELS["FC"]: DEFAULT_LABELS["FB"], DEFAULT_LABELS["TCM"]: DEFAULT_LABELS["TB"],
            DEFAULT_LABELS["TCL"]: DEFAULT_LABELS["TB"]}
_BONES = (DEFAULT_LABELS["FB"], DEFAULT_LABELS["TB"])
_VALUES = tuple(sorted(DEFAULT_LABELS.values()))


def smooth_noise(rng: np.random.Generator, shape, spacing, scale_mm: float = 5.0) -> np.ndarray:
    """Smooth random field ``(X, Y, Z) float32``, roughly unit variance, correlation length ~scale_mm."""
    factors = [max(int(round(scale_mm / s)), 1) for s in spacing]
    mats = [interpolation_matrix(n, f) for n, f in zip(shape, factors)]
    coarse = rng.standard_normal([m[1] for m in mats]).astype(np.float32)
    return upsample(coarse, [m[0] for m in mats]) * np.float32(1.6)


# --- the original steps: ``step(out, truth, spacing, rng, p)``, editing ``out`` in place ----------------
def boundary_noise(out, truth, spacing, rng, p: BoundaryNoise) -> None:
    """Step 1: flip boundary voxels inside / just outside each structure where ``|n| > threshold``."""
    noise = smooth_noise(rng, truth.shape, spacing, p.scale_mm)
    for value in _VALUES:
        m = truth == value
        box = crop_box(m)
        if box is None:
            continue
        mb, nb, ob = m[box], noise[box], out[box]
        inner = cube_erode(mb)
        ring_in = mb & ~inner & (nb < -p.threshold)
        ring_out = cube_dilate(mb) & ~mb & (ob == 0) & (nb > p.threshold)
        ob[ring_in & (ob == value)] = 0
        ob[ring_out] = value


def label_confusion(out, truth, spacing, rng, p: LabelConfusion) -> None:
    """Step 2: per cartilage with ``probability``, a ball on its bone interface takes the bone's label."""
    for cart, bone in _BONE_OF.items():
        if rng.random() < p.probability:
            box = crop_box(out == cart)
            if box is None:
                continue
            interface = (out[box] == cart) & cube_dilate(out[box] == bone)
            c = random_voxel(rng, interface)
            if c is not None:
                sl, mask = ball(out.shape, c + box_origin(box), rng.uniform(*p.radius_mm), spacing)
                region = out[sl]
                region[mask & (region == cart)] = bone


def missing_part(out, truth, spacing, rng, p: MissingPart) -> None:
    """Step 3: a ball of one cartilage (drawn uniformly) is cleared."""
    cart = rng.choice(list(_BONE_OF))
    c = random_voxel(rng, out == cart)
    if c is not None:
        sl, mask = ball(out.shape, c, rng.uniform(*p.radius_mm), spacing)
        region = out[sl]
        region[mask & (region == cart)] = 0


def holes(out, truth, spacing, rng, p: Holes) -> None:
    """Step 4: per structure, ``count`` balls inside it are cleared."""
    for value in _VALUES:
        for _ in range(int(rng.integers(p.count[0], p.count[1] + 1))):
            c = random_voxel(rng, out == value)
            if c is None:
                continue
            r = rng.uniform(*(p.bone_radius_mm if value in _BONES else p.cartilage_radius_mm))
            sl, mask = ball(out.shape, c, r, spacing)
            region = out[sl]
            region[mask & (region == value)] = 0


def protrusions(out, truth, spacing, rng, p: Protrusions) -> None:
    """Step 5: per bone, ``count`` balls centred on its boundary paint background as bone."""
    for bone in _BONES:
        box = crop_box(out == bone)
        if box is None:
            continue
        boundary = (out[box] == bone) & ~cube_erode(out[box] == bone)
        for _ in range(int(rng.integers(p.count[0], p.count[1] + 1))):
            c = random_voxel(rng, boundary)
            if c is None:
                continue
            sl, mask = ball(out.shape, c + box_origin(box), rng.uniform(*p.radius_mm), spacing)
            region = out[sl]
            region[mask & (region == 0)] = bone


def spurious_islands(out, truth, spacing, rng, p: SpuriousIslands) -> None:
    """Step 6: blobs of random structure labels a few mm off the true surfaces."""
    values = np.array(_VALUES)
    paint_islands(out, truth, spacing, rng, int(rng.integers(p.count[0], p.count[1] + 1)), truth > 0, p.radius_mm,
                  p.offset_mm, p.clearance_mm, lambda _anchor: rng.choice(values))


_SHARED_STEPS = {"boundary_noise": boundary_noise, "label_confusion": label_confusion, "missing_part": missing_part,
                 "holes": holes, "protrusions": protrusions, "spurious_islands": spurious_islands}


def mode_rng(rng: np.random.Generator, mode: str) -> np.random.Generator:
    """The random stream of a mode with a stream of its own: a child of ``rng``'s seed sequence
    (``spawn_key + (1000 + key,)``), built without drawing from or changing ``rng``."""
    seq = rng.bit_generator.seed_seq
    if not isinstance(seq, np.random.SeedSequence):
        raise KneeFMError("simulate_autoseg needs a generator seeded by a SeedSequence "
                          "(np.random.default_rng(seed) or default_rng(SeedSequence(...)))")
    child = np.random.SeedSequence(seq.entropy, spawn_key=tuple(seq.spawn_key) + (1000 + OWN_STREAM_MODES[mode],),
                                   pool_size=seq.pool_size)
    return np.random.default_rng(child)


def simulate_autoseg(labels: np.ndarray, spacing, rng: np.random.Generator,
                     errors: AutosegErrorModel | str = "under") -> np.ndarray:
    """Return a corrupted copy of ``labels`` (same shape and label values).

    ``errors``: a preset name (:data:`AUTOSEG_PRESETS`) or an :class:`AutosegErrorModel`. The
    original steps draw from ``rng`` in turn; every other mode draws from :func:`mode_rng`, so the
    original steps' output is the same with or without the other modes.
    """
    model = resolve_error_model(errors)
    spacing = np.asarray(spacing, float)
    out = labels.copy()
    for name, step in _SHARED_STEPS.items():
        params = getattr(model, name)
        if params.enabled:
            step(out, labels, spacing, rng, params)
    for name in OWN_STREAM_MODES:
        params = getattr(model, name)
        if params.enabled:
            STEPS[name](out, labels, spacing, mode_rng(rng, name), params)
    return out


__all__ = ["simulate_autoseg", "smooth_noise", "mode_rng", "AutosegErrorModel", "AUTOSEG_PRESETS"]
