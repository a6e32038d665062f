"""Rigid ICP (Open3D) with a robust multi-start, and the nearest-vertex point map it induces.

Direction: the *source* (template) is moved onto the *target* (subject); the returned 4×4
``transform`` maps source world-mm coordinates into the target frame, ``x_dst ≈ R x_src + t``, and
``t2s[i]`` is the target vertex nearest to the transformed source vertex ``i``.

Robust start: ICP is a local method and converges to a wrong minimum from a rotation of ~90°.
Candidates are therefore (i) the identity rotation with aligned centroids (all shapes live in
world mm of similarly oriented scans, so this is usually the right basin), and (ii) the four
*proper* rotations ``R = E_dst D E_srcᵀ`` (``D = diag(±1, ±1, ±1)``, ``det R = +1``) mapping the
source's area-weighted principal axes onto the target's (eigenvectors are defined up to sign;
reflections are excluded). Every candidate runs the coarse levels on a random subsample and is
scored by the symmetric mean squared closest-point distance (both directions, so a candidate that
covers only part of the target scores badly); the best one runs the fine level on all points.

Coarse to fine: the maximum correspondence distances shrink geometrically from ``0.5`` to
``0.02`` of the target's RMS radius (about 25 mm → 1 mm for a femur), so early levels accept gross
misalignment and the last level ignores outlying pairs. Point-to-plane (target normals) converges
quadratically near the solution; point-to-point is available for clouds without normals.
Left/right (medial/lateral) ambiguity of near-symmetric structures is resolved only to the extent
the geometry differs; ``candidates="identity"`` trusts the scanner frame instead.

Orientation prior (``max_rotation_deg``, default 60°): label maps carry their world frame in the
affine, and knee MRI is acquired in a standard anatomical orientation, so two subjects differ by
a rotation of a few tens of degrees at most. A near-symmetric structure (a tibial cartilage plate
is close to an ellipse; a bone cut by the field of view) fits almost equally well rotated by
180° about an axis, and the symmetric closest-point score alone picks such a flip for some
pairs. Candidates whose converged rotation exceeds ``max_rotation_deg`` are therefore ruled
out (unless every candidate does); ``max_rotation_deg=None`` removes the prior for data of
arbitrary orientation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from kneefm.errors import KneeFMError


@dataclass
class RigidICPResult:
    """Outcome of :func:`rigid_icp`.

    Shapes:
        transform: (4, 4) source -> target, ``x_dst = transform[:3, :3] @ x_src + transform[:3, 3]``.
    """

    transform: np.ndarray
    score: float                  # symmetric mean squared closest-point distance (mm²) of the winner
    rmse: float                   # Open3D inlier RMSE at the finest level (mm)
    fitness: float                # Open3D fraction of source points with a pair at the finest level
    candidate: int                # index of the winning start (0 = identity, 1..4 = principal axes)
    candidate_scores: list = field(default_factory=list)


def _check_points(P, name: str) -> np.ndarray:
    P = np.asarray(P, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 4:
        raise KneeFMError(f"ICP {name}: expected (n >= 4, 3) points, got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise KneeFMError(f"ICP {name}: points contain NaN or inf")
    return P


def weighted_principal_axes(P: np.ndarray, weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Centroid ``(3,)`` and principal axes ``(3, 3)`` (columns, by decreasing variance) of points."""
    w = np.ones(len(P)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    c = w @ P
    X = P - c
    cov = (X * w[:, None]).T @ X
    evals, evecs = np.linalg.eigh(cov)
    return c, evecs[:, ::-1]


def start_candidates(src: np.ndarray, dst: np.ndarray, src_weights=None, dst_weights=None,
                     candidates: str = "all") -> list[np.ndarray]:
    """Initial 4×4 transforms: identity rotation and/or the 4 proper principal-axes alignments.

    All candidates map the source centroid onto the target centroid.
    """
    if candidates not in ("all", "identity", "pca"):
        raise KneeFMError(f"unknown ICP candidates {candidates!r}; choose 'all', 'identity' or 'pca'")
    cs, Es = weighted_principal_axes(src, src_weights)
    cd, Ed = weighted_principal_axes(dst, dst_weights)
    rotations = []
    if candidates in ("all", "identity"):
        rotations.append(np.eye(3))
    if candidates in ("all", "pca"):
        for signs in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1), (-1, -1, -1), (1, 1, -1),
                      (1, -1, 1), (-1, 1, 1)):
            R = Ed @ np.diag(signs) @ Es.T
            if np.linalg.det(R) > 0:
                rotations.append(R)
    out = []
    for R in rotations:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, cd - R @ cs
        out.append(T)
    return out


def _apply(T: np.ndarray, P: np.ndarray) -> np.ndarray:
    return P @ T[:3, :3].T + T[:3, 3]


def _cloud(P: np.ndarray, normals: np.ndarray | None = None):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(normals)
    return pc


def rigid_icp(source: np.ndarray, target: np.ndarray, target_normals: np.ndarray | None = None, *,
              source_weights: np.ndarray | None = None, target_weights: np.ndarray | None = None,
              method: str = "point_to_plane", candidates: str = "all",
              distance_fractions: tuple[float, ...] = (0.5, 0.15, 0.05, 0.02), max_iter: int = 30,
              n_coarse: int = 800, n_fine: int | None = None, seed: int = 0,
              max_rotation_deg: float | None = 60.0) -> RigidICPResult:
    """Robust coarse-to-fine rigid ICP of ``source`` onto ``target`` (module docstring).

    ``distance_fractions`` × the target's RMS radius are the max-correspondence distances of the
    levels; all but the last run on ``n_coarse`` random points for every start candidate, the last
    for the winner only, on all points (or on ``n_fine`` random ones, enough for a rough
    pre-alignment).

    Shapes:
        source: (n, 3), target: (m, 3), target_normals: (m, 3) (required for point-to-plane),
        weights: (n,) / (m,) for the principal axes (e.g. vertex areas) -> :class:`RigidICPResult`.
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    src = _check_points(source, "source")
    dst = _check_points(target, "target")
    if method == "point_to_plane":
        if target_normals is None:
            raise KneeFMError("point-to-plane ICP needs target normals (or use method='point_to_point')")
        target_normals = np.asarray(target_normals, float)
        if target_normals.shape != dst.shape:
            raise KneeFMError(f"target normals {target_normals.shape} do not match target points {dst.shape}")
        estimation = reg.TransformationEstimationPointToPlane()
    elif method == "point_to_point":
        estimation = reg.TransformationEstimationPointToPoint(False)
    else:
        raise KneeFMError(f"unknown ICP method {method!r}; choose 'point_to_plane' or 'point_to_point'")
    if len(distance_fractions) < 1 or any(f <= 0 for f in distance_fractions):
        raise KneeFMError(f"distance_fractions must be positive, got {distance_fractions}")

    radius = float(np.sqrt(np.mean(np.sum((dst - dst.mean(0)) ** 2, axis=1))))
    distances = [f * radius for f in distance_fractions]
    rng = np.random.default_rng(seed)
    s_idx = rng.choice(len(src), min(n_coarse, len(src)), replace=False)
    d_idx = rng.choice(len(dst), min(n_coarse, len(dst)), replace=False)
    normals = target_normals
    if n_fine is not None and n_fine < len(src):
        f_idx = rng.choice(len(src), int(n_fine), replace=False)
        src_full, dst_full = _cloud(src[f_idx]), _cloud(dst, normals)
    else:
        src_full, dst_full = _cloud(src), _cloud(dst, normals)
    src_sub = _cloud(src[s_idx])
    dst_sub = _cloud(dst[d_idx], None if normals is None else normals[d_idx])
    dst_tree, src_tree = cKDTree(dst), cKDTree(src)
    criteria = reg.ICPConvergenceCriteria(relative_fitness=1e-9, relative_rmse=1e-9, max_iteration=max_iter)

    def score(T: np.ndarray) -> float:
        fwd = dst_tree.query(_apply(T, src[s_idx]))[0]
        Ti = np.linalg.inv(T)
        bwd = src_tree.query(_apply(Ti, dst[d_idx]))[0]
        return float(0.5 * (np.mean(fwd ** 2) + np.mean(bwd ** 2)))

    starts = start_candidates(src, dst, source_weights, target_weights, candidates)
    results = []
    for T in starts:
        for dist in distances[:-1]:
            T = np.asarray(reg.registration_icp(src_sub, dst_sub, dist, T, estimation, criteria).transformation)
        results.append((score(T), T))
    scores = [s for s, _ in results]
    allowed = np.ones(len(results), dtype=bool)
    if max_rotation_deg is not None:
        allowed = np.array([rotation_angle_deg(T) <= max_rotation_deg for _, T in results])
        if not allowed.any():
            allowed[:] = True
    best = int(np.argmin(np.where(allowed, scores, np.inf)))
    T = results[best][1]
    fine = reg.registration_icp(src_full, dst_full, distances[-1], T, estimation, criteria)
    T_fine = np.asarray(fine.transformation)
    s_fine = score(T_fine)
    if s_fine <= scores[best]:
        T = T_fine
    return RigidICPResult(transform=T, score=min(s_fine, scores[best]), rmse=float(fine.inlier_rmse),
                          fitness=float(fine.fitness), candidate=best, candidate_scores=scores)


def rotation_angle_deg(T: np.ndarray) -> float:
    """Angle (degrees) of the rotation part of a rigid 4×4 transform: ``arccos((tr R - 1) / 2)``."""
    c = (np.trace(np.asarray(T)[:3, :3]) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def icp_pointmap(template, subject, **params) -> tuple[np.ndarray, RigidICPResult]:
    """Rigidly align the template Shape onto the subject Shape and match nearest vertices.

    Returns ``t2s`` (n_T,) int64, ``t2s[i] = argmin_j ||R x_T,i + t − x_S,j||``, and the ICP result
    (``transform`` template -> subject). ``params`` go to :func:`rigid_icp`.
    """
    res = rigid_icp(template.verts, subject.verts, subject.normals, source_weights=template.vertex_areas,
                    target_weights=subject.vertex_areas, **params)
    t2s = cKDTree(subject.verts).query(_apply(res.transform, template.verts), workers=-1)[1].astype(np.int64)
    return t2s, res
