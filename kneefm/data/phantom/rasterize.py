"""Rasterise one subject's five structures onto its voxel grid (coarse-to-fine).

The label of voxel ``v`` with world centre ``x_v = A [v; 1]`` is decided by the canonical
implicit functions at ``q_v = F(x_v)`` (``F`` = world -> canonical map). To stay fast:

1. ``q`` and both bone distances ``f_B(q)`` are evaluated exactly on a coarse grid (every
   ``c``-th voxel), and ``f_B`` is upsampled to all voxels by separable trilinear
   interpolation (three small matrix products).
2. Voxels whose interpolated ``|f_B|`` exceeds ``band`` mm take its sign; voxels within the
   band of a bone surface, and candidate cartilage voxels (``-band < f_B < t_max + band``
   inside the coarse articular region), get ``q`` by trilinear interpolation of the coarse
   ``q`` (the warp is smooth at the coarse scale) and exact implicit functions.
3. Clean-up as in real segmentations: bones take precedence over cartilage; cartilage
   voxels touching (26-neighbourhood) the other joint side's cartilage or bone are cleared so
   femoral and tibial structures are separated by at least one voxel; each structure keeps its
   largest face-connected component (one component, so it meshes to one surface); the outermost
   voxel layer is cleared so every surface is closed.

Shapes:
    labels: (X, Y, Z) uint8; affine: (4, 4), axis-aligned, mm.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from kneefm.structures import DEFAULT_LABELS

from .anatomy import COMPARTMENTS, KneeAnatomy, femoral_cartilage_region, tibial_cartilage_region
from .deformation import SubjectDeformation
from .voxel_ops import bounding_box, crop_box, cube_dilate

_FACES = ndimage.generate_binary_structure(3, 1)


def grid_shape(fov_mm, spacing) -> tuple[int, int, int]:
    """Number of voxels per axis covering ``fov_mm`` at ``spacing``."""
    fov = np.broadcast_to(np.asarray(fov_mm, float), (3,))
    return tuple(int(n) for n in np.round(fov / np.asarray(spacing, float)))


def interpolation_matrix(n_fine: int, factor: int) -> tuple[np.ndarray, int]:
    """Linear-interpolation matrix ``W (n_fine, n_coarse)`` from coarse nodes ``i = factor j``."""
    n_coarse = (n_fine - 1) // factor + 2
    i = np.arange(n_fine)
    j0 = i // factor
    w = (i % factor) / factor
    W = np.zeros((n_fine, n_coarse), np.float32)
    W[i, j0] = 1.0 - w
    W[i, j0 + 1] = w
    return W, n_coarse


def upsample(coarse: np.ndarray, mats: list[np.ndarray]) -> np.ndarray:
    """Separable trilinear upsampling ``coarse (c0, c1, c2) -> (n0, n1, n2)``."""
    c0, c1, c2 = coarse.shape
    f = (mats[0] @ coarse.reshape(c0, c1 * c2)).reshape(-1, c1, c2)
    f = np.matmul(mats[1], f)
    return f @ mats[2].T


def gather_trilinear(coarse: np.ndarray, idx: np.ndarray, factor: int) -> np.ndarray:
    """Trilinear interpolation of ``coarse (c0, c1, c2, d)`` at fine voxel indices ``idx (m, 3)``.

    ``u = idx / factor``, ``i0 = floor(u)``, ``f = u - i0`` (float32); the result is
    ``sum_{corner k in {0,1}^3, in np.ndindex order} w_k coarse[i0 + k]`` with
    ``w_k = (w_0 w_1) w_2``, ``w_a = f_a`` if ``k_a`` else ``1 - f_a``, accumulated from 0 in that
    order (the order and grouping of every float operation is fixed: the phantom depends on it bit
    for bit). The corners are gathered by flat index into ``coarse`` viewed as ``(c0 c1 c2, d)``.
    """
    u = idx / factor
    i0 = np.floor(u).astype(np.int64)
    fr = (u - i0).astype(np.float32)
    c0, c1, c2 = coarse.shape[:3]
    flat = coarse.reshape(c0 * c1 * c2, -1)
    base = (i0[:, 0] * c1 + i0[:, 1]) * c2 + i0[:, 2]
    weights = []
    for a in range(3):
        f = np.ascontiguousarray(fr[:, a])
        weights.append((1.0 - f, f))          # weight of corner 0 / corner 1 along axis a
    out = 0.0
    for k0 in (0, 1):
        for k1 in (0, 1):
            w01 = weights[0][k0] * weights[1][k1]
            for k2 in (0, 1):
                w = w01 * weights[2][k2]
                out = out + w[:, None] * np.take(flat, base + ((k0 * c1 + k1) * c2 + k2), axis=0)
    return out


def largest_component_in_box(mask: np.ndarray):
    """``(box, kept)``: the bounding box of ``mask`` (three slices; ``None`` if empty) and its
    largest 6-connected (face-connected) component as a boolean array of the box's shape (every
    voxel of ``mask`` lies in its bounding box, so nothing outside it is kept)."""
    box = bounding_box(mask)
    if box is None:
        return None, None
    sub = mask[box]
    lab, n = ndimage.label(sub, structure=_FACES)
    if n <= 1:
        return box, sub
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    return box, lab == sizes.argmax()


def largest_component(mask: np.ndarray) -> np.ndarray:
    """Largest 6-connected (face-connected) component of a boolean mask (full-grid mask)."""
    box, kept = largest_component_in_box(mask)
    if box is None:
        return mask
    out = np.zeros_like(mask)
    out[box] = kept
    return out


def dilate(mask: np.ndarray, iterations: int = 1) -> np.ndarray:
    """26-neighbourhood binary dilation, computed in the mask's bounding box padded by ``iterations``."""
    out = np.zeros_like(mask)
    box = crop_box(mask, iterations)
    if box is None:
        return out
    # exact: a voxel farther than ``iterations`` from the box is farther than that from every mask
    # voxel (Chebyshev distance), so it stays False; the box is clipped only at the grid's faces,
    # where the full-grid dilation also sees False outside
    out[box] = cube_dilate(mask[box], iterations)
    return out


def nearest_upsample(coarse: np.ndarray, shape, factor: int) -> np.ndarray:
    """Fine array ``(n0, n1, n2)`` with ``fine[i] = coarse[i // factor]`` (per axis), by ``repeat``
    (``coarse`` of shape ``(c0, c1, c2)``, ``c_a * factor >= n_a``)."""
    out = coarse
    for axis, n in enumerate(shape):
        out = np.repeat(out, factor, axis=axis)[(slice(None),) * axis + (slice(0, n),)]
    return out


def rasterize_subject(anatomy: KneeAnatomy, deformation: SubjectDeformation, affine: np.ndarray,
                      shape: tuple[int, int, int], coarse_factor: int = 3, band_mm: float = 1.0) -> np.ndarray:
    """Label map ``(X, Y, Z) uint8`` (FB=1, FC=2, TB=3, TCM=4, TCL=5) of one subject."""
    mats, cshape = zip(*(interpolation_matrix(n, coarse_factor) for n in shape))
    cidx = np.stack(np.meshgrid(*(np.arange(c) * coarse_factor for c in cshape), indexing="ij"), -1).reshape(-1, 3)
    xw = cidx @ affine[:3, :3].T + affine[:3, 3]
    qc = deformation.world_to_canonical(xw).astype(np.float32)
    qx, qy, qz = qc.T
    q_coarse = qc.reshape(*cshape, 3)
    t_max = anatomy.max_thickness_mm * 1.6  # world thickness can exceed canonical by the local stretch
    regions = {"FC": femoral_cartilage_region(qx, qy, qz)}
    regions.update({n: tibial_cartilage_region(qx, qy, qz, n) for n in COMPARTMENTS})
    cart_of = {"FB": ("FC",), "TB": ("TCM", "TCL")}

    masks: dict[str, np.ndarray] = {}
    for bone in ("FB", "TB"):
        f_up = upsample(anatomy.bone_sdf(bone, qx, qy, qz).astype(np.float32).reshape(cshape), list(mats))
        inside = f_up < -band_mm
        near = np.abs(f_up) <= band_mm
        shell = (f_up > -band_mm) & (f_up < t_max + band_mm)
        cand = {}
        for cart in cart_of[bone]:
            reg_c = cube_dilate((regions[cart] > 0).reshape(cshape))
            cand[cart] = shell & nearest_upsample(reg_c, shape, coarse_factor)
        evaluate = near.copy()
        for c in cand.values():
            evaluate |= c
        flat = np.flatnonzero(evaluate)
        idx = np.stack(np.unravel_index(flat, shape), 1)
        q = gather_trilinear(q_coarse, idx, coarse_factor)
        x, y, z = q[:, 0], q[:, 1], q[:, 2]
        fb = anatomy.bone_sdf(bone, x, y, z)
        bone_mask = inside.ravel()
        bone_mask[flat] = fb < 0
        masks[bone] = bone_mask.reshape(shape)
        for cart, cmask in cand.items():
            sel = cmask.ravel()[flat]
            t = anatomy.cartilage_thickness(cart, x[sel], y[sel], z[sel])
            f = fb[sel]
            m = np.zeros(int(np.prod(shape)), bool)
            m[flat[sel]] = (f > 0) & (f <= t) & (t >= 0.3)
            masks[cart] = m.reshape(shape)

    bones = masks["FB"] | masks["TB"]
    for cart in ("FC", "TCM", "TCL"):
        masks[cart] &= ~bones
    masks["TB"] &= ~masks["FB"]
    femoral_side = dilate(masks["FC"] | masks["FB"])
    masks["TCM"] &= ~femoral_side
    masks["TCL"] &= ~femoral_side
    masks["FC"] &= ~dilate(masks["TB"])

    labels = np.zeros(shape, np.uint8)
    for name in ("FB", "TB", "FC", "TCM", "TCL"):
        m = masks[name]
        for a in range(3):
            sl = [slice(None)] * 3
            sl[a] = [0, shape[a] - 1]
            m[tuple(sl)] = False
        box, kept = largest_component_in_box(m)
        if box is not None:
            labels[box][kept] = DEFAULT_LABELS[name]
    return labels
