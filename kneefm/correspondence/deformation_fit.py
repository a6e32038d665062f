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
smoothest functions on the template: ``m`` = 1 is a translation). Starting from ``D⁰``, the map's
registered points ``p`` projected on the basis (least squares), it alternates:

* ``q ← `` for each deformed vertex ``y_i``, the subject vertex nearest in ``[position, w_n ·
  normal]``: the deformed template's own vertex normals against the subject's (``w_n`` in mm: a
  normal turned by 90° costs as much as ``w_n · sqrt(2)`` mm of distance). The normal term keeps a
  thin shell's inner layer from snapping onto its outer one (cartilage is 1–4 mm thick);
* ``D ← argmin_D Σ_i w_i (d(y_i, q_i)² + mu ||y_i − p_i||²)``, ``y = x + Phi_m D``, with the
  map's points ``p`` as a prior of weight ``mu`` and the data term ``d`` either

  - ``"plane"`` (default): point-to-plane, ``d = n_iᵀ (y_i − q_i)`` with ``n_i`` the subject's
    normal at ``q_i``. The surface then pulls only across itself, where it tells where the
    template is; along itself, where a nearly flat region (a tibial plate) does not pin the
    deformation down, it leaves the decision to the map. Per row the weight is the 3 × 3 matrix
    ``K_i = n_i n_iᵀ + mu I`` (positive definite only with ``mu > 0``), so the normal equations
    couple the three coordinates: ``Σ_i w_i (b_i b_iᵀ) ⊗ K_i vec(D) = Σ_i w_i b_i ⊗ (n_i n_iᵀ
    (q_i − x_i) + mu (p_i − x_i))`` with ``b_i`` row ``i`` of ``Phi_m`` (3m × 3m);
  - ``"point"``: point-to-point, ``d = ||y_i − q_i||``: weighted least squares towards
    ``(q + mu p) / (1 + mu)`` (m × m normal equations, shared by the three coordinates). Every
    target pulls along the surface as well; on a plate whose extent differs from the
    template's, that drags rim to rim.

  The weights ``w`` are the vertex areas on all vertices, or on a farthest-point sample of
  vertices the samples' surface cells.

It stops when the deformation's weighted RMS change ``sqrt(Σ w_i ||Phi_m ΔD||_i² / Σ w_i)`` falls
below ``tol_mm`` or after ``max_iter`` iterations (a target-based rule would not stop: with the
point-to-plane term the deformed vertices slide freely between nearly equidistant subject
vertices); the targets of the last deformation are then placed on the subject's triangles (the
precise projection of :func:`~kneefm.correspondence.surface_points.precise_pointmap` in the same
joint space) for all template vertices. With ``"point"`` and positions alone (``w_n = 0``) no
iteration can increase ``Σ w_i (||y_i − q_i||² + mu ||y_i − p_i||²)`` (both steps minimise it over
their variable: the argument of rigid ICP); otherwise it is an alternation whose target step
minimises a different distance than its fit step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from kneefm.correspondence.surface_points import SurfacePoints, precise_pointmap
from kneefm.errors import KneeFMError
from kneefm.geometry.mesh_ops import vertex_normals
from kneefm.geometry.shape import Shape


DATA_TERMS = ("plane", "point")


@dataclass(frozen=True)
class DeformationFit:
    """The result of :func:`fit_smooth_deformation`.

    Shapes: surface: n_T points on the subject; coefficients (m, 3) mm; iterations int;
    rms_moves: (iterations,) the deformation's weighted RMS change in each iteration, mm;
    energies: (iterations,) ``Σ w_i (d(y_i, q_i)² + mu ||y_i − p_i||²) / Σ w_i`` (mm²) after each
    iteration's target step (``p`` the start points, ``d`` the data term).
    """

    surface: SurfacePoints
    coefficients: np.ndarray
    iterations: int
    rms_moves: np.ndarray
    energies: np.ndarray


def check_deformation_params(n_basis, normal_weight_mm, max_iter, tol_mm, map_weight, data_term) -> None:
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
    if data_term not in DATA_TERMS:
        raise KneeFMError(f"the deformation fit's data term must be one of {DATA_TERMS}, got {data_term!r}")
    if data_term == "plane" and map_weight <= 0:
        raise KneeFMError("the point-to-plane deformation fit needs a map weight > 0 (nothing else holds the "
                          f"template along a flat surface), got {map_weight}")


def _coupled_normal_equations(B_s: np.ndarray, weights: np.ndarray, normals: np.ndarray, mu: float,
                              gram: np.ndarray) -> np.ndarray:
    """``Σ_i w_i (b_i b_iᵀ) ⊗ (n_i n_iᵀ + mu I)`` as a (3m, 3m) matrix, index ``3 k + a``.

    Shapes: B_s (s, m), weights (s,), normals (s, 3), gram = ``B_sᵀ W B_s`` (m, m)."""
    m = B_s.shape[1]
    A = np.zeros((m, 3, m, 3))
    for a in range(3):
        for b in range(a, 3):
            A[:, a, :, b] = B_s.T @ ((weights * normals[:, a] * normals[:, b])[:, None] * B_s)
            A[:, b, :, a] = A[:, a, :, b]
        A[:, a, :, a] += mu * gram
    return A.reshape(3 * m, 3 * m)


def _row_normals(faces: np.ndarray, rows: np.ndarray, n_verts: int):
    """``normals(y)``: the area-weighted unit vertex normals of the mesh ``(y, faces)`` at ``rows``
    only (what :func:`~kneefm.geometry.mesh_ops.vertex_normals` gives there), from the faces that
    touch a row; an incidence matrix (s, f') sums their cross products, so an iteration costs
    those faces' cross products and no scatter over the whole mesh.

    Shapes: faces (f, 3), rows (s,) (repeats allowed); normals: y (n_verts, 3) -> (s, 3)."""
    unique, back = np.unique(rows, return_inverse=True)
    row_of = np.full(n_verts, -1, dtype=np.int64)
    row_of[unique] = np.arange(len(unique))
    touching = faces[np.any(row_of[faces] >= 0, axis=1)]                      # (f', 3)
    corner_rows = row_of[touching]                                            # (f', 3), -1: not a row
    hit = corner_rows >= 0
    incidence = sp.csr_matrix((np.ones(int(hit.sum())), (corner_rows[hit], np.nonzero(hit)[0])),
                              shape=(len(unique), len(touching)))

    def normals(y: np.ndarray) -> np.ndarray:
        a, b, c = y[touching[:, 0]], y[touching[:, 1]], y[touching[:, 2]]
        summed = incidence @ np.cross(b - a, c - a)
        return (summed / np.maximum(np.linalg.norm(summed, axis=1), 1e-300)[:, None])[back]

    return normals


def fit_smooth_deformation(template: Shape, subject: Shape, start: np.ndarray, transform: np.ndarray,
                           n_basis: int = 20, normal_weight_mm: float = 1.0, max_iter: int = 30,
                           tol_mm: float = 0.02, map_weight: float = 0.03, samples: np.ndarray | None = None,
                           sample_weights: np.ndarray | None = None, data_term: str = "plane") -> DeformationFit:
    """Band-limited non-rigid ICP of the template onto the subject from a map (module docstring).

    Args:
        start: (n_T, 3) the map's registered points on the subject (the prior ``p``), or (s, 3):
            those of the ``samples`` only (all the iterations use).
        transform: (4, 4) rigid template -> subject pre-alignment (``x = R v + t``).
        n_basis: ``m``, eigenfunctions of the template spanning the displacement (<= template.k).
        normal_weight_mm: ``w_n`` of the joint nearest-vertex search (0: positions only).
        max_iter, tol_mm: iteration cap, and the RMS change of the deformation that stops it earlier.
        map_weight: ``mu``, the weight of the start points as a prior of every fit.
        samples, sample_weights: template vertex indices (s,) and their surface cells (s,) on
            which the iterations run (None: every vertex, weights = vertex areas); the last
            placement always covers every vertex.
        data_term: ``"plane"`` (point-to-plane, needs ``mu > 0``) or ``"point"`` (point-to-point).

    Shapes: -> :class:`DeformationFit` with n_T surface points.
    """
    check_deformation_params(n_basis, normal_weight_mm, max_iter, tol_mm, map_weight, data_term)
    m = int(n_basis)
    if template.k < m:
        raise KneeFMError(f"the deformation basis needs {m} eigenfunctions, the template has {template.k}",
                          subject=template.subject_id or None, structure=template.structure or None)
    start = np.asarray(start, dtype=np.float64)
    at_samples = samples is not None and start.shape == (len(samples), 3)
    if not (start.shape == (template.n_verts, 3) or at_samples) or not np.all(np.isfinite(start)):
        expected = f"({template.n_verts}, 3)" + ("" if samples is None else f" or ({len(samples)}, 3)")
        raise KneeFMError(f"the deformation fit needs finite start points {expected}, got {start.shape}",
                          subject=subject.subject_id or None, structure=subject.structure or None)
    R, t = np.asarray(transform, dtype=np.float64)[:3, :3], np.asarray(transform, dtype=np.float64)[:3, 3]
    x = template.verts @ R.T + t                                              # (n_T, 3)
    basis = template.evecs[:, :m]                                             # (n_T, m)
    rows = np.arange(template.n_verts) if samples is None else np.asarray(samples, dtype=np.int64)
    weights = template.vertex_areas[rows] if sample_weights is None else np.asarray(sample_weights, float)
    B_s, x_s = basis[rows], x[rows]
    gram = B_s.T @ (weights[:, None] * B_s)                                   # B_sᵀ W B_s (m, m)
    w_n = float(normal_weight_mm)
    # the joint search space; without a normal term the positions alone (same distances, no
    # normals of the deformed template to compute in every iteration)
    dst = np.c_[subject.verts, w_n * subject.normals] if w_n > 0 else subject.verts   # (n_S, 6 or 3)
    tree = cKDTree(dst)

    row_normals = _row_normals(template.faces, rows, template.n_verts) if w_n > 0 else None

    def deformed_rows(D):
        """The deformed rows ``y_s`` (s, 3) and their search embedding (s, 3 or 6)."""
        y = x + basis @ D
        return y[rows], (np.c_[y[rows], w_n * row_normals(y)] if w_n > 0 else y[rows])

    mu = float(map_weight)
    anchor = start if at_samples else start[rows]                            # p on the rows (s, 3)

    def fit_point(target):
        """argmin_D Σ w ||x + Phi D − target||² (m × m normal equations)."""
        return np.linalg.solve(gram, B_s.T @ (weights[:, None] * (target - x_s)))

    def fit(q, n):
        if data_term == "point":
            return fit_point((q + mu * anchor) / (1.0 + mu))
        rhs = n * np.sum(n * (q - x_s), axis=1, keepdims=True) + mu * (anchor - x_s)    # (s, 3)
        A = _coupled_normal_equations(B_s, weights, n, mu, gram)
        return np.linalg.solve(A, (B_s.T @ (weights[:, None] * rhs)).reshape(3 * m)).reshape(m, 3)

    def energy(y, q, n):
        r = y - q
        data = np.sum(n * r, axis=1) ** 2 if data_term == "plane" else np.sum(r ** 2, axis=1)
        return float(weights @ (data + mu * np.sum((y - anchor) ** 2, axis=1)) / weights.sum())

    D = fit_point(anchor)                                  # the map, band-limited
    moves, energies = [], []
    for _ in range(int(max_iter)):
        y_s, emb_s = deformed_rows(D)
        nearest = tree.query(emb_s)[1]
        q, n = subject.verts[nearest], subject.normals[nearest]
        energies.append(energy(y_s, q, n))
        D_new = fit(q, n)
        moves.append(np.sqrt(float(weights @ np.sum((B_s @ (D_new - D)) ** 2, axis=1) / weights.sum())))
        D = D_new
        if moves[-1] <= tol_mm:
            break
    y = x + basis @ D
    emb = np.c_[y, w_n * vertex_normals(y, template.faces)] if w_n > 0 else y
    surface = precise_pointmap(emb, dst, subject.faces, tree.query(emb)[1])
    return DeformationFit(surface, D, len(moves), np.asarray(moves), np.asarray(energies))
