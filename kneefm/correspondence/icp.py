"""Rigid ICP (Open3D): the plain one from the knees' alignment, improved only where clearly better; its nearest-vertex point map.

Direction: the *source* (template) is moved onto the *target* (subject); the returned 4×4
``transform`` maps source world-mm coordinates into the target frame, ``x_dst ≈ R x_src + t``, and
``t2s[i]`` is the target vertex nearest to the transformed source vertex ``i``.

Design (:func:`rigid_icp`):

1. Start 0 is the plain ICP, exactly, from the start rotation ``R0``: the identity (the scanner
   frame, ``start_rotation=None``), or, as :func:`shape_icp` and every matcher pass it, the
   rotation of the two knees' alignment (:mod:`kneefm.correspondence.knee_frame`; "Rotating the
   scan" below). Then: aligned (vertex-mean) centroids,
   point-to-point, maximum correspondence distance 10 mm then 3 mm, Open3D's defaults (at most
   30 steps per level, relative 1e-6 stops), all source points. Of its level results the one
   with the lowest *symmetric score* is kept: the 3 mm level lets a bone or cartilage shell cut
   differently by the field of view slide into a worse overall fit (it raised the score in 48 of
   75 phantom pairs; keeping the 10 mm result there is where kneefm gains on the plain ICP).
2. Symmetric score: the mean of the two mean squared closest-point distances (source -> target
   and back, so a fit covering part of the target scores badly), on farthest-point samples of
   ``n_coarse`` points of both surfaces. The samples start at the point farthest from the
   centroid, so they do not depend on the vertex order and move with the surface.
3. Alternatives replace start 0 only on a clearly better score, ``margin=0.5``: a symmetric RMS
   at most half of start 0's. They are (i) the four *proper* rotations ``R = E_dst D E_srcᵀ``
   (``D = diag(±1, ±1, ±1)``, ``det R = +1``) mapping the area-weighted principal axes of source
   onto target, for rotations of ~90° or more where any ICP from the identity fails (their coarse
   levels run on the farthest-point sample; the best one runs the last level only when it is
   ahead by the margin already), and (ii) with ``method="point_to_plane"`` a point-to-plane
   last level from the winner.
4. Orientation prior (``max_rotation_deg``, default 60°), measured from ``R0``: once the knees
   are aligned, a structure needs at most a small turn more, so an alternative rotating the
   source by more than that beyond ``R0`` is ruled out (and principal-axes starts beyond 90° are
   not run); ``max_rotation_deg=None`` for shapes of arbitrary relative orientation.
5. Levels in mm, not in fractions of the structure's radius (``distance_fractions`` still
   offers that): the coarse level has to cover the misalignment left after aligning centroids
   (~10 mm between knee scans, whatever the structure), and the last level has to exceed the
   nearest-vertex gap between two subjects' surfaces (mesh spacing 0.6-2.5 mm plus anatomical
   difference), which does not shrink with the size of the structure either. The former last
   level, 0.02 × RMS radius, was 0.2 mm on a tibial cartilage plate (edge 0.64 mm) and 0.7 mm on
   a femur (edge 2.5 mm): below the vertex spacing, so it fitted the few pairs that happened to
   be close.

Evidence: ``experiments/icp_ablation.py`` (16-subject phantom, template -> 15 subjects, mean
correspondence error in mm over every template vertex; "moved": each subject rotated 10-20°,
shifted <= 10 mm and its vertices permuted). The former kneefm ICP (multi-start of 5, 60° cap,
point-to-plane, levels 0.5 / 0.15 / 0.05 / 0.02 × radius, coarse levels on a random 800-point
subsample) lost to the plain ICP on every structure, as on real knees (FB 4.30 vs 3.59, TB 5.48
vs 4.28, FC 4.13 vs 3.46, TCM 2.30 vs 1.54, TCL 2.52 vs 1.32; mean 3.75 vs 2.84, 4 flipped pairs),
and by the symmetric score in 66 of 75 pairs. Removing one difference at a time (mean mm,
phantom / moved): point-to-plane -> point-to-point 3.22 / 3.27 (point-to-plane lets the fit
slide along smooth shells and shafts, and the nearest-vertex map slides with it); absolute 10 /
3 mm levels 3.16 / 3.31; last level removed 3.42 / 3.58; principal-axes starts removed 3.75 /
3.93 (never needed on the phantom); all points instead of the subsample 3.71 / 3.76 (12× slower)
- but the random subsample made the result depend on the vertex order (1.6 mm mean displacement
of the registered template after a permutation); the 60° cap removed 4.71 / 6.09 (9 / 15 flipped
plates): the prior is what kept principal-axes starts from flipping TCM / TCL. With all five
removed 2.76 / 3.01. The present design: 2.70 / 2.98 (FB 3.31, TB 4.03, FC 3.33, TCM 1.52, TCL
1.32; moved 3.38, 4.37, 3.36, 2.06, 1.72), no flips, never a higher symmetric score than the
plain ICP (0 of 150 pairs), displacement after a vertex permutation 0.000 mm. A 10 % margin for
the alternatives lets principal-axes starts win in 11 plate pairs on an 8-31 % lower symmetric
RMS, 7 of them 0.1-3.8 mm worse (TCM 1.72, TCL 1.76 on the phantom): a near-symmetric plate fits
a wrong in-plane rotation about as well, hence the 50 % margin. The point-to-plane candidate
never won; relative levels (0.3 / 0.09 × radius) gave 2.66 / 2.99 mm but lost to the plain ICP
by the symmetric score in 22 of 150 pairs.

Cost: the plain ICP plus the two farthest-point samples, the scores and one or two screened
principal-axes starts: formerly 0.150 s per pair against 0.123 s for the plain ICP timed beside it
(1.22×, single-threaded, 4K-vertex shapes, 2 shared cores). Two cuts, neither changing a result
on the phantom: the samples are drawn ~8× faster (:mod:`kneefm.geometry.sampling`, the same
indices), and a principal-axes start runs its coarse level on the first ``n_start=250`` points
of the 500-point sample (a farthest-point prefix, so no second sample; the scores keep all 500):
the start only has to find a basin, and it wins only by half the RMS. Measured on 28 phantom FC
pairs, interleaved: 1.20× the plain ICP with 500, 1.08× with 250, the same 28 transforms bit for
bit. Per structure, as in the pseudo-ground-truth stage (``experiments/icp_ablation.py --pseudo-gt
8``: 28 pairs each, ICP + both nearest-vertex maps, median s/pair on loaded cores), kneefm / plain
before -> now: FB 1.22 -> 1.17×, TB 1.36 -> 1.14×, FC 1.16 -> 1.15×, TCM 1.38 -> 1.14×, TCL 1.77
-> 1.51× (the smallest plates: the fixed 500-point scores weigh most), all maps identical. What is left
over the plain ICP is that one start (~4 %), the scores and the KD-trees: start 0 *is* the plain
ICP, so kneefm cannot be cheaper than it without giving up "never worse".

A rigid motion of the target still moves the result by ~0.9 mm on the phantom (0.84 mm for the
plain ICP): the identity start *is* the orientation prior, and 30 point-to-point steps have not
settled on sliding shapes; with more steps (``max_iter``) and a single basin the result moves with the target (tests).

Rotating the scan. Translations of the subject and any relabelling of its vertices leave the
result exactly where it was (centroids aligned; samples and scores keyed on geometry). A rotation
did not, while start 0 was the identity: that assumes template and subject were scanned in the
same orientation, and a rotated scan breaks it. Converging fully does not cure it, because the
identity and a start 10-20° away settle in different local minima (measured on plate pairs:
truncated energies 0.216 against 0.141 mm², both fixed points). Two rotation-equivariant starts
were tried, measured with ``experiments/icp_ablation.py`` (16-subject phantom, template -> 15
subjects; "moved": each subject, all its structures, rotated 10-20°, shifted <= 10 mm and
relabelled), mean error in mm (FB / TB / FC / TCM / TCL), on the phantom as generated and on the
moved copies, and the mean drift of the registered template on the moved copy:

=================================== ============================== ============================== ========
start 0                              phantom                        moved                          drift
=================================== ============================== ============================== ========
identity (the plain ICP)             3.59 / 4.28 / 3.46 / 1.54 / 1.32  3.57 / 4.49 / 3.46 / 2.07 / 1.72  0.84 mm
identity + kneefm (scanner frame)    3.31 / 4.03 / 3.33 / 1.52 / 1.32  3.38 / 4.37 / 3.36 / 2.06 / 1.72  0.89 mm
grid ±30/60/90° per structure        3.38 / 4.32 / 3.29 / 1.93 / 2.38  (the same)                     0.016 mm
**knees' alignment** (default)       3.36 / 4.01 / 3.25 / 1.53 / 1.39  3.36 / 4.01 / 3.25 / 1.53 / 1.39  0.000 mm
=================================== ============================== ============================== ========

The grid search (``rotation_search_deg``, :func:`equivariant_grid_start`; kept as an option for
shapes without anchors) picks each structure's start by its symmetric score, and a tibial plate's
in-plane rotations score nearly alike: it lost 27 % / 80 % on TCM / TCL. The knees' alignment
picks the start from the femur and tibia together, which a wrong turn does not fit (a prototype on the
full FB + TB meshes: 0.7-6.3° from the true knee rotation of those 15 subjects, mean 2.6°; the
identity was 4.8-15.5° from it), and
it is the same on the moved copies to 0.000 mm. Against the scanner frame it is within 1.5 % on
FB / TB / TCM, 2.4 % better on FC and 5 % worse on TCL (1.39 against 1.32 mm) on scans that share
the template's orientation, as the phantom's do, and better on every structure once they do not
(TCM 1.53 against 2.06, TCL 1.39 against 1.72). The price of the invariance: start 0 is no longer
the plain ICP, so the plain ICP's symmetric score was lower in 17 of 75 phantom pairs (0 with the
scanner frame), and TCL's mean error is 5 % above the plain ICP's on the unmoved phantom, while
every other structure's is below it (TCM by 1 %, the others by 6 %). ``align_frame="scanner"`` (``method.params.align_frame``)
restores the former behaviour, with the "never worse than the plain ICP" guarantee, for data known
to be scanned alike. The knees' alignment costs ~15-20 ms per pair (memoised per pair, shared by
the structures of a ``structure=all`` run).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from kneefm.errors import KneeFMError
from kneefm.geometry.sampling import farthest_point_indices
from kneefm.linalg import axis_angle_rotation


@dataclass
class RigidICPResult:
    """Outcome of :func:`rigid_icp`.

    Shapes:
        transform: (4, 4) source -> target, ``x_dst = transform[:3, :3] @ x_src + transform[:3, 3]``.
    """

    transform: np.ndarray
    score: float                  # symmetric mean squared closest-point distance (mm², module doc) of the winner
    rmse: float                   # Open3D inlier RMSE of the winner's last-level run (mm)
    fitness: float                # fraction of source points with a pair in that run
    candidate: int                # index of the winning start (0 = plain ICP from the identity, 1..4 = principal axes)
    candidate_scores: list = field(default_factory=list)   # per start: score of start 0's result / of a principal-axes
    #                                                        start after its coarse levels (nan: not run)
    refined: str = "point_to_point"   # the objective of the winner's last level ("point_to_plane" if that won)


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


def _level_distances(radius: float, distances_mm, distance_fractions) -> list[float]:
    if distance_fractions is not None:
        levels = [float(f) * radius for f in distance_fractions]
        name = "distance_fractions"
    else:
        levels = [float(d) for d in distances_mm]
        name = "distances_mm"
    if len(levels) < 1 or any(not np.isfinite(d) or d <= 0 for d in levels):
        raise KneeFMError(f"{name} must be positive, got {distance_fractions if distance_fractions else distances_mm}")
    return levels


def rigid_icp(source: np.ndarray, target: np.ndarray, target_normals: np.ndarray | None = None, *,
              source_weights: np.ndarray | None = None, target_weights: np.ndarray | None = None,
              method: str = "point_to_point", candidates: str = "all",
              distances_mm: tuple[float, ...] = (10.0, 3.0), distance_fractions: tuple[float, ...] | None = None,
              max_iter: int = 30, coarse_iter: int = 30, n_coarse: int = 500, n_fine: int | None = None,
              n_start: int | None = 250,
              seed: int = 0, max_rotation_deg: float | None = 60.0, margin: float = 0.5,
              tolerance: float = 1e-6, rotation_search_deg: tuple[float, ...] = (),
              start_rotation: np.ndarray | None = None) -> RigidICPResult:
    """Rigid ICP of ``source`` onto ``target`` that never loses to the plain ICP (module docstring).

    Start 0 (``candidates`` ``"all"`` or ``"identity"``) is the plain ICP: identity rotation from
    aligned centroids, point-to-point at the maximum correspondence distances ``distances_mm``
    (or ``distance_fractions`` × the target's RMS radius, when given), ``max_iter`` Open3D steps
    each, on all source points (or a farthest-point sample of ``n_fine``); of its levels the one
    with the lowest symmetric score is kept. The principal-axes starts (``"all"``, ``"pca"``) run
    the coarse levels on the first ``n_start`` (250; ``None``: all ``n_coarse``) points of the
    source's farthest-point sample of ``n_coarse`` (``coarse_iter`` steps), and the point-to-plane
    refinement (``method="point_to_plane"``) is tried last; either
    replaces start 0 only where its symmetric RMS closest-point distance is lower by more than
    ``margin`` (0.5: at most half of it). ``seed`` is accepted for compatibility; nothing is random.
    ``tolerance``: Open3D's relative fitness / RMSE stop of the fine levels (its default 1e-6).

    ``rotation_search_deg`` (off by default): start 0 becomes the best of a grid of starts, rotated
    by ``±angle`` about 7 axes from the principal-axes alignment closest to the identity
    (:func:`equivariant_grid_start`), instead of the identity. That makes the result move with a
    rotated subject (module docstring, "Rotating the scan"), at the price of the scanner-frame
    prior that the identity start is.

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
    elif method != "point_to_point":
        raise KneeFMError(f"unknown ICP method {method!r}; choose 'point_to_point' or 'point_to_plane'")
    if not 0.0 <= margin < 1.0:
        raise KneeFMError(f"margin must lie in [0, 1), got {margin}")
    radius = float(np.sqrt(np.mean(np.sum((dst - dst.mean(0)) ** 2, axis=1))))
    levels = _level_distances(radius, distances_mm, distance_fractions)

    src_tree, dst_tree = cKDTree(src), cKDTree(dst)
    s_idx = farthest_point_indices(src, n_coarse)
    d_idx = farthest_point_indices(dst, n_coarse)
    f_idx = farthest_point_indices(src, n_fine) if n_fine is not None else np.arange(len(src))
    # a farthest-point sample is greedy: its first n_start points are the sample of n_start
    src_coarse = _cloud(src[s_idx[:n_start] if n_start is not None and n_start < n_coarse else s_idx])
    src_fine = _cloud(src[f_idx])
    dst_cloud = _cloud(dst, target_normals if method == "point_to_plane" else None)
    p2p = reg.TransformationEstimationPointToPoint(False)
    criteria = reg.ICPConvergenceCriteria(tolerance, tolerance, int(max_iter))
    coarse_criteria = reg.ICPConvergenceCriteria(max_iteration=int(coarse_iter))
    keep = (1.0 - margin) ** 2           # the margin on the RMS as a factor on the mean square
    R0 = np.eye(3) if start_rotation is None else np.asarray(start_rotation, dtype=np.float64)
    if R0.shape != (3, 3) or not np.allclose(R0 @ R0.T, np.eye(3), atol=1e-6) or np.linalg.det(R0) <= 0:
        raise KneeFMError(f"start_rotation must be a (3, 3) rotation matrix, got {R0.tolist()}")

    def turn_deg(T: np.ndarray) -> float:
        """Angle (degrees) by which ``T`` rotates beyond the start rotation."""
        return float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3] @ R0.T) - 1.0) / 2.0, -1.0, 1.0))))

    def score(T: np.ndarray) -> float:
        """Symmetric mean squared closest-point distance on the two farthest-point samples (mm²)."""
        fwd = dst_tree.query(_apply(T, src[s_idx]))[0]
        bwd = src_tree.query(_apply(np.linalg.inv(T), dst[d_idx]))[0]
        return float(0.5 * (np.mean(fwd ** 2) + np.mean(bwd ** 2)))

    def clearly_better(s_alt: float, s_ref: float) -> bool:
        return s_alt < keep * s_ref - 1e-6          # (and by more than a micrometre RMS, for exact fits)

    def allowed(T: np.ndarray) -> bool:
        return max_rotation_deg is None or turn_deg(T) <= max_rotation_deg

    def run_levels(T: np.ndarray, s: float, distances, cloud, crit, estimation=p2p):
        """ICP levels from ``T`` (score ``s``): the lowest-scoring of ``T`` and the level results,
        with the Open3D inlier RMSE and fitness of the last level."""
        s_best, T_best = s, T
        for dist in distances:
            res = reg.registration_icp(cloud, dst_cloud, dist, T, estimation, crit)
            T = np.asarray(res.transformation)
            s_level = score(T)
            if s_level <= s_best:
                s_best, T_best = s_level, T
        return s_best, T_best, float(res.inlier_rmse), float(res.fitness)

    has_identity = candidates in ("all", "identity")
    starts = start_candidates(src, dst, source_weights, target_weights, candidates)
    candidate_scores = [float("nan")] * len(starts)
    best = None                              # (score, T, rmse, fitness, start index)
    if has_identity and rotation_search_deg:  # start 0: rotation-equivariant grid search (docstring)
        anchor = min(start_candidates(src, dst, source_weights, target_weights, "pca"), key=turn_deg)
        T = equivariant_grid_start(src[s_idx], dst_cloud, src.mean(0), dst.mean(0), anchor[:3, :3],
                                   rotation_search_deg, levels[:1], score,
                                   reg.ICPConvergenceCriteria(tolerance, tolerance, int(coarse_iter)),
                                   None if max_rotation_deg is None else max_rotation_deg + 30.0)
        best = (*run_levels(T, np.inf, levels, src_fine, criteria), 0)
        candidate_scores[0] = best[0]
    elif has_identity:                         # start 0: the plain ICP, exactly (from R0 when given)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R0, dst.mean(0) - R0 @ src.mean(0)
        best = (*run_levels(T, np.inf, levels, src_fine, criteria), 0)
        candidate_scores[0] = best[0]
    coarse = {}
    for k in range(1 if has_identity else 0, len(starts)):
        T = starts[k]
        # a principal-axes start far beyond the orientation prior does not end inside it: skip it
        if has_identity and max_rotation_deg is not None and turn_deg(T) > max_rotation_deg + 30.0:
            continue
        for dist in levels[:-1]:
            T = np.asarray(reg.registration_icp(src_coarse, dst_cloud, dist, T, p2p, coarse_criteria).transformation)
        coarse[k] = (score(T), T)
        candidate_scores[k] = coarse[k][0]
    alts = [k for k in coarse if allowed(coarse[k][1])] or ([] if has_identity else list(coarse))
    if alts:
        k = min(alts, key=lambda i: coarse[i][0])
        if best is None or clearly_better(coarse[k][0], best[0]):   # ahead already: run its last level
            alt = (*run_levels(*coarse[k][::-1], levels[-1:], src_fine, criteria), k)
            if best is None or (allowed(alt[1]) and clearly_better(alt[0], best[0])):
                best = alt
    s_best, T_best, rmse, fitness, k_best = best
    refined = "point_to_point"
    if method == "point_to_plane":
        s, T, r, f = run_levels(T_best, np.inf, levels[-1:], src_fine, criteria,
                                reg.TransformationEstimationPointToPlane())
        if allowed(T) and clearly_better(s, s_best):
            s_best, T_best, rmse, fitness, refined = s, T, r, f, "point_to_plane"
    return RigidICPResult(transform=T_best, score=s_best, rmse=rmse, fitness=fitness, candidate=k_best,
                          candidate_scores=candidate_scores, refined=refined)


#: rotation axes of the search grid: the three coordinate axes and the four cube diagonals
_GRID_AXES = np.concatenate([np.eye(3), np.array([[1, 1, 1], [1, 1, -1], [1, -1, 1], [-1, 1, 1]]) / np.sqrt(3.0)])


def rotation_grid(angles_deg) -> list[np.ndarray]:
    """The identity and the rotations by ``±angle`` about each of :data:`_GRID_AXES`: ``(3, 3)`` each."""
    out = [np.eye(3)]
    for angle in angles_deg:
        for axis in _GRID_AXES:
            for sign in (1.0, -1.0):
                out.append(axis_angle_rotation(axis, np.deg2rad(sign * float(angle))))
    return out


def equivariant_grid_start(src_sample, dst_cloud, src_centre, dst_centre, anchor, angles_deg, distances, score,
                           criteria, max_start_deg=None) -> np.ndarray:
    """The 4×4 start of lowest symmetric ``score`` after coarse ICP ``distances`` from each rotation
    ``anchor @ G``, ``G`` in :func:`rotation_grid` (centres aligned; starts rotating by more than
    ``max_start_deg`` skipped).

    ``anchor`` is the principal-axes alignment closest to the identity, so the set of starts moves
    with a rotated target, every ICP trajectory from it too, and the winner by the (invariant)
    score is the same: rotation equivariance by construction, up to ties in the score and to the
    ``max_start_deg`` filter at its boundary.
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    cloud = _cloud(src_sample)
    best = (np.inf, None)
    for G in rotation_grid(angles_deg):
        R = anchor @ G
        if max_start_deg is not None and rotation_angle_deg(R) > max_start_deg:
            continue
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, dst_centre - R @ src_centre
        for dist in distances:
            T = np.asarray(reg.registration_icp(cloud, dst_cloud, dist, T,
                                                reg.TransformationEstimationPointToPoint(False), criteria).transformation)
        s = score(T)
        if s < best[0]:
            best = (s, T)
    return best[1]


def rotation_angle_deg(T: np.ndarray) -> float:
    """Angle (degrees) of the rotation part of a rigid 4×4 transform: ``arccos((tr R - 1) / 2)``."""
    c = (np.trace(np.asarray(T)[:3, :3]) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def shape_icp(template, subject, align_frame: str = "knee", **params) -> RigidICPResult:
    """:func:`rigid_icp` of the template Shape onto the subject Shape, started in ``align_frame``
    (``"knee"``: from the two knees' alignment, :func:`kneefm.correspondence.knee_frame.start_rotation`;
    ``"scanner"``: from the identity); vertex areas weigh the principal axes."""
    from kneefm.correspondence.knee_frame import start_rotation

    return rigid_icp(template.verts, subject.verts, subject.normals, source_weights=template.vertex_areas,
                     target_weights=subject.vertex_areas, start_rotation=start_rotation(template, subject, align_frame),
                     **params)


def icp_pointmap(template, subject, **params) -> tuple[np.ndarray, RigidICPResult]:
    """Rigidly align the template Shape onto the subject Shape and match nearest vertices.

    Returns ``t2s`` (n_T,) int64, ``t2s[i] = argmin_j ||R x_T,i + t − x_S,j||``, and the ICP result
    (``transform`` template -> subject). ``params`` go to :func:`shape_icp` (``align_frame``) and
    :func:`rigid_icp`.
    """
    res = shape_icp(template, subject, **params)
    t2s = cKDTree(subject.verts).query(_apply(res.transform, template.verts), workers=-1)[1].astype(np.int64)
    return t2s, res
