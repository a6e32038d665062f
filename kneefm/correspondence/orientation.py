"""Extrinsic orientation prior: what intrinsic functional maps cannot see.

Intrinsic quantities (eigenfunctions, HKS/WKS, and any isometry-invariant descriptor) are blind
to the two failure modes that matter most for knee structures:

* **left–right (medial–lateral) flips**: a near-symmetric structure has an intrinsic
  self-symmetry, so the functional map of the reflection fits the descriptors as well as the
  true one (it is another orthogonal ``C``);
* **thin cartilage plates**: top and bottom surfaces of a plate ~2 mm thick are intrinsically
  near-identical, the low eigenfunctions barely separate them, and both sides get confused.

All shapes are in world mm of similarly oriented scans, so extrinsic information is trustworthy
once the template is rigidly pre-aligned to the subject (:func:`rigid_prealign`, the robust ICP of
:mod:`kneefm.correspondence.icp`). The prior then adds per-vertex *extrinsic channels*
(:func:`extrinsic_channels`): aligned, centred coordinates divided by the subject's RMS radius,
and aligned unit normals. They are used twice, both optional:

1. as extra descriptor channels before the functional-map fit (their spectral coefficients are
   appended to ``A``, ``B``): the coordinate functions are smooth, so they are well represented
   by 35 eigenfunctions and pin down the flip;
2. as extra coordinates of the spectral embedding in every point-map step: the normals, which
   flip sign between the two faces of a plate, are high-frequency at the rim and poorly
   represented spectrally, but separate top from bottom directly in the nearest-neighbour search.

Weights are dimensionless, relative to the spread of the spectral embedding: a channel block of
weight ``w`` is scaled to RMS spread ``w · sqrt(k / area)``, the RMS row norm of ``Phi``
(``Σ_i m_i ||Phi_i||² = k``).

:func:`extrinsic_distortion` scores a point map by its residual after the best rigid motion
(area-weighted Kabsch, no reflection): a flipped map has a large residual even when it is
intrinsically perfect. Matchers can use it to choose among candidate maps.
"""

from __future__ import annotations

import numpy as np

from kneefm.correspondence.validation import check_pointmap
from kneefm.errors import KneeFMError
from kneefm.geometry.shape import Shape
from kneefm.linalg import thin_svd


def rigid_prealign(template: Shape, subject: Shape, mode: str = "icp", align_frame: str = "knee", **icp_params) -> np.ndarray:
    """4×4 rigid transform template -> subject: ``"icp"`` (robust ICP), ``"centroid"``
    (area-weighted centroids aligned), or ``"none"`` (identity).

    ``align_frame`` (:mod:`kneefm.correspondence.knee_frame`): ``"knee"`` starts the ICP from the two
    knees' alignment and gives ``"centroid"`` its rotation, so the prior moves with a rotated scan;
    ``"scanner"`` uses the identity rotation (the scan's axes)."""
    from kneefm.correspondence.icp import shape_icp
    from kneefm.correspondence.knee_frame import start_rotation

    if mode == "none":
        return np.eye(4)
    if mode == "centroid":
        R = start_rotation(template, subject, align_frame)
        R = np.eye(3) if R is None else R
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = (subject.vertex_areas @ subject.verts / subject.area
                    - R @ (template.vertex_areas @ template.verts / template.area))
        return T
    if mode == "icp":
        T = shape_icp(template, subject, align_frame, **icp_params).transform
        # Open3D's ICP differs between calls by ~1e-14 (summation order); the functional-map
        # pipeline downstream (nearest neighbours in embeddings, iterative refinement) amplifies
        # that into different maps, so round it away: runs are reproducible from their seed.
        # What is rounded moves with the subject: the rotation relative to the start rotation R0
        # (the knees' alignment), and the translation beyond the alignment of the vertex means.
        # (Rounding the absolute rotation and translation made a rotated or shifted subject come
        # out ~5e-10 off, which fm_optimization's descriptor fit amplified into other vertices.)
        R0 = start_rotation(template, subject, align_frame)
        R0 = np.eye(3) if R0 is None else R0
        R = R0 @ np.round(R0.T @ T[:3, :3], 9)
        centred = subject.verts.mean(0) - R @ template.verts.mean(0)
        out = np.eye(4)
        out[:3, :3], out[:3, 3] = R, centred + np.round(T[:3, 3] - centred, 9)
        return out
    raise KneeFMError(f"unknown pre-alignment {mode!r}; choose 'icp', 'centroid' or 'none'")


def aligned_geometry(template: Shape, subject: Shape, transform: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Dimensionless extrinsic functions of both shapes, in the template's frame.

    Subject points go through the inverse of ``transform`` (template -> subject); both point sets
    are centred on the subject's area-weighted centroid and divided by its RMS radius; subject
    normals are rotated back. (The same functions as in the subject's frame, each row rotated by
    ``R^T``: every use, a Frobenius data term or a nearest-neighbour distance, is invariant to that.
    In the template's frame the template's functions do not depend on the subject at all, and the
    subject's do not change when the subject is scanned rotated: a rotated scan changes them by
    float rounding only, where in the subject's frame every value rotated, and the descriptor
    optimisation of ``fm_optimization`` amplified the difference.)

    Shapes:
        transform: (4, 4) -> coords_T (n_T, 3), coords_S (n_S, 3), normals_T (n_T, 3), normals_S (n_S, 3).
    """
    transform = np.asarray(transform, float)
    if transform.shape != (4, 4):
        raise KneeFMError(f"transform must be 4x4, got {transform.shape}")
    R, t = transform[:3, :3], transform[:3, 3]
    c = subject.vertex_areas @ subject.verts / subject.area
    radius = float(np.sqrt(subject.vertex_areas @ np.sum((subject.verts - c) ** 2, axis=1) / subject.area))
    centre_in_template = (c - t) @ R                                  # R^T (c - t)
    return ((template.verts - centre_in_template) / radius, ((subject.verts - c) @ R) / radius,
            template.normals, subject.normals @ R)


def extrinsic_channels(template: Shape, subject: Shape, transform: np.ndarray, coords: float = 1.0,
                       normals: float = 1.0, k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Weighted extrinsic channels for the point-map embedding (module docstring).

    Blocks of :func:`aligned_geometry` scaled by ``weight · sqrt(k / area)`` of their own shape, so
    that weight 1 has the RMS spread of the spectral embedding ``Phi[:, :k]``; a zero weight drops
    the block.

    Shapes:
        transform: (4, 4) -> (n_T, p), (n_S, p) with p in {0, 3, 6}.
    """
    cT, cS, nT, nS = aligned_geometry(template, subject, transform)
    scale_t = np.sqrt((k or template.k) / template.area)
    scale_s = np.sqrt((k or subject.k) / subject.area)
    blocks_t, blocks_s = [], []
    for w, bt, bs in ((coords, cT, cS), (normals, nT, nS)):
        if w:
            blocks_t.append(w * scale_t * bt)
            blocks_s.append(w * scale_s * bs)
    if not blocks_t:
        return np.zeros((template.n_verts, 0)), np.zeros((subject.n_verts, 0))
    return np.concatenate(blocks_t, axis=1), np.concatenate(blocks_s, axis=1)


def kabsch(P: np.ndarray, Q: np.ndarray, weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Proper rotation ``R`` and translation ``t`` minimising ``Σ w_i ||R p_i + t − q_i||²``.

    Shapes:
        P, Q: (n, 3), weights: (n,) -> R (3, 3) with det +1, t (3,).
    """
    w = np.ones(len(P)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    cp, cq = w @ P, w @ Q
    H = ((P - cp) * w[:, None]).T @ (Q - cq)
    U, _, Vt = thin_svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    return R, cq - R @ cp


def extrinsic_distortion(t2s: np.ndarray, template: Shape, subject: Shape) -> float:
    """Area-weighted RMS residual (mm) of the best rigid fit of the template onto ``subject.verts[t2s]``.

    Direction: ``t2s`` template -> subject. Zero for a map that is a rigid motion; large for a
    mirror-flipped map, which no proper rotation can explain.
    """
    t2s = check_pointmap(t2s, template.n_verts, subject.n_verts)
    Q = subject.verts[t2s]
    R, t = kabsch(template.verts, Q, template.vertex_areas)
    res = np.sum((template.verts @ R.T + t - Q) ** 2, axis=1)
    return float(np.sqrt(template.vertex_areas @ res / template.area))
