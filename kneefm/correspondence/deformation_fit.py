"""A registration fitted to the subject's surface by a smooth deformation of the template.

A map (functional-map point map, precise map) decides for every template vertex *where* on the
subject it lands, vertex by vertex: nothing ties neighbouring decisions together beyond what the
spectral embedding smooths, and regions of a few centimetres can slide along the surface by
several millimetres. The anatomical correspondence between two knees, though, is a smooth
deformation. This step keeps the map's decision where it is consistent with one and moves it
where it is not: non-rigid ICP whose deformation is band-limited to the template's first ``m``
Laplace–Beltrami eigenfunctions, started from the map.

Model. Template vertices ``x_i`` (rigidly moved onto the subject by the map's pre-alignment),
vertex areas ``a_i``, eigenfunctions ``Phi_m`` (n_T, m) with ``Phi_mᵀ M Phi_m = I``; a deformation
``y = x + Phi_m D`` with coefficients ``D`` (m, 3) (a displacement field in the span of the ``m``
smoothest functions on the template: ``m`` = 1 is a translation). Alternation, from targets
``q⁰`` = the map's registered points:

* ``D ← argmin_D Σ_i w_i (||y_i − q_i||² + mu ||y_i − p_i||²)`` with ``y = x + Phi_m D`` and
  ``p = q⁰`` the map's own points, a second target of weight ``mu`` (the map as a prior: where the
  surface does not pin a deformation down, e.g. sliding along a nearly flat plate, the map
  decides): weighted least squares towards ``(q + mu p) / (1 + mu)`` (on all vertices with
  ``w = a``, the projection ``D = Phi_mᵀ M ((q + mu p) / (1 + mu) − x)``; on a farthest-point sample
  of vertices, ``w`` are the samples' surface cells and the small ``m × m`` normal equations are
  solved);
* ``q ← `` for each deformed vertex ``y_i``, the subject vertex nearest in ``[position, w_n ·
  normal]``: the deformed template's own vertex normals against the subject's (``w_n`` in mm: a
  normal turned by 90° costs as much as ``w_n · sqrt(2)`` mm of distance). The normal term keeps a
  thin shell's inner layer from snapping onto its outer one (cartilage is 1–4 mm thick).

It stops when the targets' area-weighted RMS move falls below ``tol_mm`` or after ``max_iter``
iterations; the last targets are then placed on the subject's triangles (the precise projection
of :func:`~kneefm.correspondence.surface_points.precise_pointmap` in the same joint space) for
all template vertices. With the position term alone (``w_n = 0``) no iteration can increase
``Σ w_i (||y_i − q_i||² + mu ||y_i − p_i||²)`` (both steps minimise it over their variable: the
argument of rigid ICP); with normals it is an alternation on the joint distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from kneefm.correspondence.surface_points import SurfacePoints, precise_pointmap
from kneefm.errors import KneeFMError
from kneefm.geometry.mesh_ops import vertex_normals
from kneefm.geometry.shape import Shape


@dataclass(frozen=True)
class DeformationFit:
    """The result of :func:`fit_smooth_deformation`.

    Shapes: surface: n_T points on the subject; coefficients (m, 3) mm; iterations int;
    rms_moves: (iterations,) the targets' area-weighted RMS move of each iteration, mm;
    energies: (iterations,) ``Σ w_i (||y_i − q_i||² + mu ||y_i − p_i||²) / Σ w_i`` (mm²) after
    each iteration's target step (positions only; ``p`` the start points).
    """

    surface: SurfacePoints
    coefficients: np.ndarray
    iterations: int
    rms_moves: np.ndarray
    energies: np.ndarray


def check_deformation_params(n_basis, normal_weight_mm, max_iter, tol_mm, map_weight=0.0) -> None:
    """Clear errors for the parameters of :func:`fit_smooth_deformation`."""
    if int(n_basis) < 1:
        raise KneeFMError(f"the deformation basis needs >= 1 eigenfunction, got {n_basis}")
    if not np.isfinite(normal_weight_mm) or normal_weight_mm < 0:
        raise KneeFMError(f"the deformation fit's normal weight must be >= 0 mm, got {normal_weight_mm}")
    if int(max_iter) < 0:
        raise KneeFMError(f"the deformation fit's iteration cap must be >= 0, got {max_iter}")
    if not np.isfinite(map_weight) or map_weight < 0:
        raise KneeFMError(f"the deformation fit's map weight must be >= 0, got {map_weight}")
    if not np.isfinite(tol_mm) or tol_mm < 0:
        raise KneeFMError(f"the deformation fit's tolerance must be >= 0 mm, got {tol_mm}")


def fit_smooth_deformation(template: Shape, subject: Shape, start: np.ndarray, transform: np.ndarray,
                           n_basis: int = 20, normal_weight_mm: float = 1.0, max_iter: int = 30,
                           tol_mm: float = 0.01, map_weight: float = 0.3, samples: np.ndarray | None = None,
                           sample_weights: np.ndarray | None = None) -> DeformationFit:
    """Band-limited non-rigid ICP of the template onto the subject from a map (module docstring).

    Args:
        start: (n_T, 3) the map's registered points on the subject (the first targets).
        transform: (4, 4) rigid template -> subject pre-alignment (``x = R v + t``).
        n_basis: ``m``, eigenfunctions of the template spanning the displacement (<= template.k).
        normal_weight_mm: ``w_n`` of the joint nearest-vertex search (0: positions only).
        max_iter, tol_mm: iteration cap, and the RMS target move that stops it earlier.
        map_weight: ``mu``, the weight of the start points as a second target of every fit.
        samples, sample_weights: template vertex indices (s,) and their surface cells (s,) on
            which the iterations run (None: every vertex, weights = vertex areas); the last
            placement always covers every vertex.

    Shapes: -> :class:`DeformationFit` with n_T surface points.
    """
    check_deformation_params(n_basis, normal_weight_mm, max_iter, tol_mm, map_weight)
    m = int(n_basis)
    if template.k < m:
        raise KneeFMError(f"the deformation basis needs {m} eigenfunctions, the template has {template.k}",
                          subject=template.subject_id or None, structure=template.structure or None)
    start = np.asarray(start, dtype=np.float64)
    if start.shape != (template.n_verts, 3) or not np.all(np.isfinite(start)):
        raise KneeFMError(f"the deformation fit needs finite start points ({template.n_verts}, 3), got {start.shape}",
                          subject=subject.subject_id or None, structure=subject.structure or None)
    R, t = np.asarray(transform, dtype=np.float64)[:3, :3], np.asarray(transform, dtype=np.float64)[:3, 3]
    x = template.verts @ R.T + t                                              # (n_T, 3)
    basis = template.evecs[:, :m]                                             # (n_T, m)
    rows = np.arange(template.n_verts) if samples is None else np.asarray(samples, dtype=np.int64)
    weights = template.vertex_areas[rows] if sample_weights is None else np.asarray(sample_weights, float)
    B_s = basis[rows]
    # weighted least squares on the rows: (B_sᵀ W B_s) D = B_sᵀ W (q − x)
    gram = B_s.T @ (weights[:, None] * B_s)
    w_n = float(normal_weight_mm)
    # the joint search space; without a normal term the positions alone (same distances, no
    # normals of the deformed template to compute in every iteration)
    dst = np.c_[subject.verts, w_n * subject.normals] if w_n > 0 else subject.verts   # (n_S, 6 or 3)
    tree = cKDTree(dst)

    def deformed(D):
        y = x + basis @ D
        return y, (np.c_[y, w_n * vertex_normals(y, template.faces)] if w_n > 0 else y)

    mu = float(map_weight)
    anchor = start[rows]

    def fit(q_rows):
        target = (q_rows + mu * anchor) / (1.0 + mu)
        return np.linalg.solve(gram, B_s.T @ (weights[:, None] * (target - x[rows])))

    def mean_sq(a, b):
        return float(weights @ np.sum((a - b) ** 2, axis=1) / weights.sum())

    q = anchor
    D = fit(q)
    moves, energies = [], []
    for _ in range(int(max_iter)):
        y, emb = deformed(D)
        q_new = subject.verts[tree.query(emb[rows])[1]]
        moves.append(np.sqrt(mean_sq(q_new, q)))
        energies.append(mean_sq(y[rows], q_new) + mu * mean_sq(y[rows], anchor))
        q = q_new
        D = fit(q)
        if moves[-1] <= tol_mm:
            break
    _, emb = deformed(D)
    surface = precise_pointmap(emb, dst, subject.faces, tree.query(emb)[1])
    return DeformationFit(surface, D, len(moves), np.asarray(moves), np.asarray(energies))
