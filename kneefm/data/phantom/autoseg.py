"""Simulated automatic segmentation: the true label map with realistic, seeded errors.

Errors applied, in order (all sizes in mm, converted with the voxel spacing):

1. boundary noise: a smooth random field ``n`` (Gaussian noise on a ~5 mm lattice,
   trilinearly upsampled); boundary voxels of each structure are removed where
   ``n < -tau`` and the background voxels just outside are added where ``n > tau``;
2. label confusion: inside 1-2 balls on a cartilage-bone interface cartilage voxels take the
   bone's label;
3. missing part: a ball (r 5-8 mm) of one cartilage is cleared;
4. holes: small balls (r 1.5-3.5 mm) inside bones and cartilage are cleared;
5. protrusions: 1-2 balls (r 3-5 mm) centred on a bone boundary paint background as bone;
6. spurious islands: up to 4 small blobs (r 1.5-3 mm) of random structure labels in the
   background, 4-10 mm off a surface and not touching it.

Shapes:
    labels: (X, Y, Z) uint8 in, (X, Y, Z) uint8 out; spacing: (3,) mm.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from kneefm.structures import DEFAULT_LABELS

from .rasterize import interpolation_matrix, upsample

_CUBE = np.ones((3, 3, 3), bool)
_BONE_OF = {DEFAULT_LABELS["FC"]: DEFAULT_LABELS["FB"], DEFAULT_LABELS["TCM"]: DEFAULT_LABELS["TB"],
            DEFAULT_LABELS["TCL"]: DEFAULT_LABELS["TB"]}


def smooth_noise(rng: np.random.Generator, shape, spacing, scale_mm: float = 5.0) -> np.ndarray:
    """Smooth random field ``(X, Y, Z) float32``, roughly unit variance, correlation length ~scale_mm."""
    factors = [max(int(round(scale_mm / s)), 1) for s in spacing]
    mats = [interpolation_matrix(n, f) for n, f in zip(shape, factors)]
    coarse = rng.standard_normal([m[1] for m in mats]).astype(np.float32)
    return upsample(coarse, [m[0] for m in mats]) * np.float32(1.6)


def _ball(labels_shape, center, radius_mm, spacing):
    """Slices of the ball's bounding box and the ball mask inside it."""
    r = np.ceil(radius_mm / np.asarray(spacing)).astype(int)
    lo = np.maximum(np.asarray(center) - r, 0)
    hi = np.minimum(np.asarray(center) + r + 1, labels_shape)
    grids = np.ogrid[tuple(slice(a, b) for a, b in zip(lo, hi))]
    d2 = sum(((g - c) * s) ** 2 for g, c, s in zip(grids, center, spacing))
    return tuple(slice(a, b) for a, b in zip(lo, hi)), d2 <= radius_mm ** 2


def _crop(mask, pad=2):
    """Bounding box of ``mask`` padded by ``pad`` voxels (``None`` if empty)."""
    if not mask.any():
        return None
    box = ndimage.find_objects(mask.astype(np.uint8))[0]
    return tuple(slice(max(s.start - pad, 0), min(s.stop + pad, n)) for s, n in zip(box, mask.shape))


def _random_voxel(rng, mask):
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return None
    return np.array(np.unravel_index(idx[rng.integers(len(idx))], mask.shape))


def simulate_autoseg(labels: np.ndarray, spacing, rng: np.random.Generator, noise_threshold: float = 0.9
                     ) -> np.ndarray:
    """Return a corrupted copy of ``labels`` (same shape and label values)."""
    spacing = np.asarray(spacing, float)
    out = labels.copy()
    noise = smooth_noise(rng, labels.shape, spacing)
    for value in sorted(DEFAULT_LABELS.values()):
        m = labels == value
        box = _crop(m)
        if box is None:
            continue
        mb, nb, ob = m[box], noise[box], out[box]
        inner = ndimage.binary_erosion(mb, _CUBE)
        ring_in = mb & ~inner & (nb < -noise_threshold)
        ring_out = ndimage.binary_dilation(mb, _CUBE) & ~mb & (ob == 0) & (nb > noise_threshold)
        ob[ring_in & (ob == value)] = 0
        ob[ring_out] = value

    for cart, bone in _BONE_OF.items():          # cartilage / bone label confusion
        if rng.random() < 0.6:
            box = _crop(out == cart)
            if box is None:
                continue
            interface = (out[box] == cart) & ndimage.binary_dilation(out[box] == bone, _CUBE)
            c = _random_voxel(rng, interface)
            if c is not None:
                c = c + [b.start for b in box]
                sl, ball = _ball(out.shape, c, rng.uniform(3.0, 5.0), spacing)
                region = out[sl]
                region[ball & (region == cart)] = bone

    cart = rng.choice(list(_BONE_OF))            # a missing part of one cartilage
    c = _random_voxel(rng, out == cart)
    if c is not None:
        sl, ball = _ball(out.shape, c, rng.uniform(5.0, 8.0), spacing)
        region = out[sl]
        region[ball & (region == cart)] = 0

    for value in sorted(DEFAULT_LABELS.values()):  # holes
        for _ in range(int(rng.integers(1, 3))):
            c = _random_voxel(rng, out == value)
            if c is None:
                continue
            r = rng.uniform(2.0, 3.5) if value in (DEFAULT_LABELS["FB"], DEFAULT_LABELS["TB"]) else rng.uniform(1.0, 1.8)
            sl, ball = _ball(out.shape, c, r, spacing)
            region = out[sl]
            region[ball & (region == value)] = 0

    for bone in (DEFAULT_LABELS["FB"], DEFAULT_LABELS["TB"]):  # protrusions
        box = _crop(out == bone)
        if box is None:
            continue
        boundary = (out[box] == bone) & ~ndimage.binary_erosion(out[box] == bone, _CUBE)
        for _ in range(int(rng.integers(1, 3))):
            c = _random_voxel(rng, boundary)
            if c is None:
                continue
            c = c + [b.start for b in box]
            sl, ball = _ball(out.shape, c, rng.uniform(3.0, 5.0), spacing)
            region = out[sl]
            region[ball & (region == 0)] = bone

    values = np.array(sorted(DEFAULT_LABELS.values()))
    for _ in range(int(rng.integers(2, 5))):  # spurious islands a few mm off the surfaces
        anchor = _random_voxel(rng, labels > 0)
        if anchor is None:
            break
        r = rng.uniform(1.5, 3.0)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        c = np.round(anchor + direction * (r + rng.uniform(4.0, 10.0)) / spacing).astype(int)
        if np.any(c < 0) or np.any(c >= labels.shape):
            continue
        sl, ball = _ball(out.shape, c, r + 1.5, spacing)
        if (labels[sl][ball] != 0).any():
            continue
        sl, ball = _ball(out.shape, c, r, spacing)
        region = out[sl]
        region[ball & (region == 0)] = rng.choice(values)
    return out
