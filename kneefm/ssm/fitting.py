"""Fitting a shape model to new shapes: exact (Eq. 11), regularised (Eq. 13), pose + shape (Eq. 14).

Notation: observed coordinate rows ``o`` (the structures present), ``A = Omega_o^{1/2} P_o``,
``z = Omega_o^{1/2} (Y_o - mean_o)``, ``Lambda = diag(eigenvalues)``. ``weighted=True`` uses the
model's coordinate weights Omega (identity for a PDM; for SOMOS the G-SVD metric of Eq. 11);
``weighted=False`` is the unweighted data term of Eq. 13 as printed.

- Exact fit (``reg_weight = 0``): ``b = argmin ||A b - z||^2`` (minimum-norm least squares). With all
  structures observed and ``weighted=True`` it equals Eq. 11, ``b = P^T Omega (Y - mean)``.
- Regularised, ``form="map"`` (default, stable): Levenberg–Marquardt on the stacked residual
  ``r(b) = [A b - z ; sqrt(w) Lambda^{-1/2} b]``, Jacobian ``[A ; sqrt(w) Lambda^{-1/2}]``; the
  minimiser is ``b = (A^T A + w Lambda^{-1})^{-1} A^T z`` — the MAP estimate, equal to the mean of
  the posterior shape model with isotropic observation noise of variance ``w`` (mm^2).
- Regularised, ``form="paper"``: Eq. 13 as printed, ``||A b - z||^2 + w / g(b)`` with the Gaussian
  density g of Eq. 12; ``w / g(b) = exp(log w + (c/2) log 2 pi + (1/2) sum log lambda + b^T
  Lambda^{-1} b / 2)`` is evaluated in log space and fitted by LM with the residual
  ``sqrt(w / g(b))`` (Jacobian ``sqrt(w / g(b)) Lambda^{-1} b / 2``). It overflows double precision
  when that exponent passes ~709 (many modes with large eigenvalues): a clear error is raised
  then. Kept to reproduce the paper (w = 1e-10 was its choice).
- Missing structures: fit on the observed rows only; ``points`` is the full instance, so the
  missing structures are predicted by ``mean + P b``.
- Pose + shape (Eq. 14, Cootes et al. 2004 / ICP): alternate (i) closest points both ways —
  each model vertex's nearest target point, and each target point's nearest model vertex,
  averaged per model vertex into a virtual target; (ii) rigid Procrustes (no reflection) of the
  model instance onto it; (iii) an exact or regularised shape step in the model frame.

Shapes:
    target (n_obs, 3) (the observed structures in model order) or (n, 3) (full, observed rows used);
    b (c,), points (n, 3); target point cloud for pose + shape (m, 3).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
from scipy.spatial import cKDTree

from kneefm.errors import KneeFMError
from kneefm.ssm.gpa import procrustes_align
from kneefm.ssm.lm import levenberg_marquardt
from kneefm.ssm.model import ShapeModel

FORMS = ("map", "paper")


@dataclass
class FitResult:
    b: np.ndarray            # (c,)
    points: np.ndarray       # (n, 3) full model instance (missing structures predicted)
    rms: float               # RMS distance (mm) over the observed vertices
    n_iter: int = 0
    converged: bool = True
    history: list[float] = field(default_factory=list)


@dataclass
class PoseShapeFit:
    b: np.ndarray              # (c,)
    rotation: np.ndarray       # (3, 3), det +1: target frame = model frame @ R.T + t
    translation: np.ndarray    # (3,)
    points: np.ndarray         # (n, 3) fitted instance in the target's frame
    history: list[float]       # symmetric mean closest-point distance (mm) per iteration
    n_iter: int
    converged: bool
    observed: tuple[str, ...] = ()  # structures that were fitted


def _observed_names(model: ShapeModel, observed) -> list[str]:
    """Structure names of ``observed`` (a name, names, or None = all of the model's)."""
    names = model.structures if observed is None else ([observed] if isinstance(observed, str) else list(observed))
    if not names:
        raise KneeFMError("at least one structure must be observed")
    return list(names)


def observed_points(model: ShapeModel, target: np.ndarray, observed=None) -> tuple[np.ndarray, np.ndarray, list]:
    """The observed rows of a target: ``(y_obs (m, 3), model vertex rows (m,), structure names)``.

    ``target`` is either the full ``(n, 3)`` instance (the observed rows are picked out) or just
    the observed structures' points in model order. ``observed`` = structure name(s), None = all.
    """
    names = _observed_names(model, observed)
    rows = model.vertex_rows(names)
    y = np.asarray(target, dtype=np.float64)
    if y.ndim != 2 or y.shape[1] != 3:
        raise KneeFMError(f"target must be (n, 3) points, got {y.shape}")
    if y.shape[0] == model.n_points and len(rows) != model.n_points:
        y = y[rows]
    if y.shape[0] != len(rows):
        raise KneeFMError(f"target has {y.shape[0]} points; observed structures {tuple(names)} have "
                          f"{len(rows)} (full model: {model.n_points})")
    if not np.isfinite(y).all():
        raise KneeFMError("target contains NaN or inf")
    return y, rows, names


def observed_design(model: ShapeModel, observed, weighted: bool, n_modes: int | None):
    """The target-independent half of the observed rows' linear system.

    Shapes: -> a = sqrt(Omega) P_obs[:, :c] (3m, c), coordinate indices (3m,), sqrt(Omega) (3m,),
    vertex rows (m,), c.
    """
    rows = model.vertex_rows(_observed_names(model, observed))
    c = model.n_modes if n_modes is None else int(n_modes)
    if not 1 <= c <= model.n_modes:
        raise KneeFMError(f"n_modes must be in 1..{model.n_modes}, got {n_modes}")
    idx = (3 * rows[:, None] + np.arange(3)).reshape(-1)
    sw = np.sqrt(model.omega[idx]) if weighted else np.ones(len(idx))
    return model.modes[idx, :c] * sw[:, None], idx, sw, rows, c


def observed_system(model: ShapeModel, target: np.ndarray, observed, weighted: bool, n_modes: int | None):
    """Linear system of the observed rows: ``a = sqrt(Omega) P_obs[:, :c]``, ``z = sqrt(Omega)(y - mean)``.

    Shapes: -> a (3m, c), z (3m,), y (m, 3), rows (m,), c.
    """
    y, rows, _ = observed_points(model, target, observed)
    a, idx, sw, _, c = observed_design(model, observed, weighted, n_modes)
    z = (y.reshape(-1) - model.mean[idx]) * sw
    return a, z, y, rows, c


def _result(model, b, y_obs, rows, **kw) -> FitResult:
    pts = model.instance(b)
    rms = float(np.sqrt(np.mean(np.sum((pts[rows] - y_obs) ** 2, axis=1))))
    return FitResult(b, pts, rms, **kw)


def paper_log_penalty(b: np.ndarray, eigenvalues: np.ndarray, reg_weight: float) -> float:
    """``log(w / g(b))`` with g the Gaussian density of Eq. 12 (diagonal covariance = eigenvalues)."""
    lam = np.asarray(eigenvalues, dtype=np.float64)
    return float(np.log(reg_weight) + 0.5 * len(lam) * np.log(2 * np.pi) + 0.5 * np.log(lam).sum()
                 + 0.5 * np.sum(b ** 2 / lam))


def least_squares_coefficients(a: np.ndarray, z: np.ndarray, ata: np.ndarray | None = None) -> np.ndarray:
    """``argmin_b ||a b - z||`` for one right-hand side ``z`` (3m,) or many ``z`` (3m, N).

    Normal equations ``(a^T a) b = a^T z`` by one Cholesky factorisation (O(m c^2), shared by every
    column of z), falling back to the minimum-norm SVD solution when ``a^T a`` is singular or
    badly conditioned (cond > 1e10). ``ata``: ``a^T a`` when the caller already has it.

    Shapes: a (3m, c), z (3m,) or (3m, N) -> (c,) or (c, N).
    """
    ata = a.T @ a if ata is None else ata
    try:
        if np.linalg.cond(ata) < 1e10:
            from scipy.linalg import cho_factor, cho_solve

            return cho_solve(cho_factor(ata), a.T @ z)
    except np.linalg.LinAlgError:
        pass
    return np.linalg.lstsq(a, z, rcond=None)[0]


def map_coefficients(model: ShapeModel, target: np.ndarray, observed=None, reg_weight: float = 0.0,
                     weighted: bool = True, n_modes: int | None = None) -> np.ndarray:
    """Closed form ``(A^T A + w Lambda^{-1})^{-1} A^T z`` (``w = 0``: least squares). Shapes: -> (c,)."""
    a, z, _, _, c = observed_system(model, target, observed, weighted, n_modes)
    if reg_weight == 0:
        return least_squares_coefficients(a, z)
    return np.linalg.solve(a.T @ a + reg_weight * np.diag(1.0 / model.eigenvalues[:c]), a.T @ z)


def fit_shape(model: ShapeModel, target: np.ndarray, observed=None, reg_weight: float = 0.0,
              form: str = "map", weighted: bool = True, n_modes: int | None = None,
              max_iter: int = 200) -> FitResult:
    """Fit coefficients to corresponded target points (exact, or regularised by LM; module docstring).

    ``observed``: structure names present in ``target`` (None = all). Shapes: target (n, 3) or
    (n_obs, 3) -> :class:`FitResult`. Many targets observed alike: :func:`fit_shapes`.
    """
    target = np.asarray(target, dtype=np.float64)
    if target.ndim != 2:
        raise KneeFMError(f"target must be (n, 3) points, got {target.shape}")
    return fit_shapes(model, target[None], observed, reg_weight, form, weighted, n_modes, max_iter)[0]


def fit_shapes(model: ShapeModel, targets: np.ndarray, observed=None, reg_weight: float = 0.0,
               form: str = "map", weighted: bool = True, n_modes: int | None = None,
               max_iter: int = 200) -> list[FitResult]:
    """:func:`fit_shape` of N targets that observe the same structures, sharing the system matrix.

    ``A`` and ``A^T A`` depend only on the model and the observed rows, so they are formed once:
    the exact fit solves all N right-hand sides with one factorisation (a test set's exact fit
    costs one ``A^T A``, O(m c^2), instead of N), and each regularised LM fit starts from the
    shared ``A^T A``. Each result equals :func:`fit_shape` of that target alone.

    Shapes: targets (N, n, 3) or (N, n_obs, 3) -> N :class:`FitResult`.
    """
    if reg_weight < 0:
        raise KneeFMError(f"reg_weight must be >= 0, got {reg_weight}")
    if form not in FORMS:
        raise KneeFMError(f"form must be one of {FORMS}, got {form!r}")
    targets = np.asarray(targets, dtype=np.float64)
    if targets.ndim != 3:
        raise KneeFMError(f"targets must be (N, n, 3) point sets, got {targets.shape}")
    if len(targets) == 0:
        return []
    ys = np.stack([observed_points(model, t, observed)[0] for t in targets])  # (N, m, 3), checked
    a, idx, sw, rows, c = observed_design(model, observed, weighted, n_modes)
    z = ((ys.reshape(len(ys), -1) - model.mean[idx]) * sw).T         # (3m, N)
    ata = a.T @ a
    if reg_weight == 0:
        b = least_squares_coefficients(a, z, ata)                    # (c, N)
        return [_result(model, b[:, i], ys[i], rows) for i in range(len(ys))]
    lam = model.eigenvalues[:c]
    if (lam <= 0).any():
        raise KneeFMError("regularised fitting needs positive eigenvalues")
    if form == "paper":
        log0 = paper_log_penalty(np.zeros(c), lam, reg_weight)
        if log0 > 700:
            raise KneeFMError(f"the paper's penalty w/g(b) overflows: log(w/g(0)) = {log0:.0f} > 700 with "
                              f"{c} modes; use form='map' (the stable MAP equivalent) or fewer modes")
    atz, ztz = a.T @ z, np.einsum("ij,ij->j", z, z)
    out = []
    for i in range(len(ys)):
        res = levenberg_marquardt(_regularised_cost(ata, atz[:, i], float(ztz[i]), lam, reg_weight, form),
                                  np.zeros(c), max_iter=max_iter)
        out.append(_result(model, res.x, ys[i], rows, n_iter=res.n_iter, converged=res.converged,
                           history=res.history))
    return out


def _regularised_cost(ata: np.ndarray, atz: np.ndarray, ztz: float, lam: np.ndarray, reg_weight: float,
                      form: str):
    """``b -> (F, g, H)`` for LM: the data term ``||A b - z||^2`` (from ``A^T A``, ``A^T z``,
    ``z^T z``) plus the MAP prior ``w b^T Lambda^{-1} b`` or the paper's ``w / g(b)``."""
    def data_term(b):
        return b @ ata @ b - 2 * b @ atz + ztz, ata @ b - atz

    if form == "map":
        prior_h = np.diag(reg_weight / lam)

        def fun(b):
            f, g = data_term(b)
            return f + reg_weight * np.sum(b ** 2 / lam), g + reg_weight * b / lam, ata + prior_h
        return fun

    def fun(b):
        f, g = data_term(b)
        u = b / lam
        pen = np.exp(paper_log_penalty(b, lam, reg_weight))  # = r_p^2, r_p = sqrt(w / g)
        return f + pen, g + pen * u / 2, ata + pen * np.outer(u, u) / 4
    return fun


def _closest_point_targets(model: ShapeModel, target_points, observed) -> tuple[tuple[str, ...], list]:
    """Observed structures and the matching groups of :func:`fit_pose_and_shape`:
    ``[(positions within the observed rows (r,), target points (m, 3)), ...]``, one group for a
    single point cloud, one per structure for ``{structure: points}``."""
    def checked(points, structure=None) -> np.ndarray:
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 3:
            raise KneeFMError(f"target point cloud must be (m >= 3, 3), got {pts.shape}", structure=structure)
        if not np.isfinite(pts).all():
            raise KneeFMError("target point cloud contains NaN or inf", structure=structure)
        return pts

    if isinstance(target_points, Mapping):
        names = tuple(s for s in model.structures if s in target_points)
        if not names:
            raise KneeFMError(f"no target of a model structure (model has {model.structures}, "
                              f"targets {tuple(target_points)})")
        rows = model.vertex_rows(names)
        groups = [(np.searchsorted(rows, np.arange(model.slices[s].start, model.slices[s].stop)),
                   checked(target_points[s], s)) for s in names]
        return names, groups
    names = model.structures if observed is None else observed
    return names, [(np.arange(len(model.vertex_rows(names))), checked(target_points))]


def fit_pose_and_shape(model: ShapeModel, target_points, observed=None, reg_weight: float = 0.0,
                       form: str = "map", weighted: bool = True, n_modes: int | None = None,
                       max_iter: int = 100, tol: float = 1e-7, symmetric: bool = True,
                       init_rotation: np.ndarray | None = None, init_translation: np.ndarray | None = None,
                       rim: np.ndarray | None = None) -> PoseShapeFit:
    """Fit pose (rigid) and shape to unregistered points (Eq. 14) by alternating closest points,
    Procrustes and :func:`fit_shape`.

    ``target_points``: one point cloud ``(m, 3)`` matched against the ``observed`` structures' rows,
    or ``{structure: (m_S, 3)}`` (e.g. meshes of a segmentation), each matched only against its
    own structure's rows (structures outside the model are ignored). Each model row's virtual
    target is the mean of its closest target point and (``symmetric``) of the target points
    whose closest model row it is; ``rim`` (bool per model vertex, (n,)): the vertices on the cut
    of an open structure (a bone cut to the images' common field of view), whose nearest target
    points are left out of that symmetric term, so that a target longer than the model (the
    segmentation's whole shaft) does not pull the cut along it. Initial pose: ``init_rotation`` (identity) and a translation
    matching centroids unless given. Stops when the symmetric closest-point distance (per
    structure, weighted by vertex count) changes by less than ``tol`` (relative).

    Shapes: -> :class:`PoseShapeFit` with points (n, 3) in the target frame.
    """
    names, groups = _closest_point_targets(model, target_points, observed)
    rows = model.vertex_rows(names)
    c = model.n_modes if n_modes is None else int(n_modes)
    b = np.zeros(c)
    x = model.instance(b)[rows]
    rot = np.eye(3) if init_rotation is None else np.asarray(init_rotation, dtype=np.float64)
    if init_translation is None:
        trans = np.concatenate([t for _, t in groups]).mean(0) - x.mean(0) @ rot.T
    else:
        trans = np.asarray(init_translation, dtype=np.float64)
    trees = [cKDTree(t) for _, t in groups]
    on_rim = np.zeros(len(rows), bool) if rim is None else np.asarray(rim, dtype=bool).reshape(-1)[rows]
    history, converged, it = [], False, 0
    for it in range(1, max_iter + 1):
        xt = x @ rot.T + trans
        virtual = np.empty_like(xt)
        dists = []
        for (pos, tgt), tree in zip(groups, trees):
            xs = xt[pos]
            d1, j1 = tree.query(xs)
            acc, cnt = tgt[j1].copy(), np.ones(len(xs))
            dist = float(d1.mean())
            if symmetric:
                d2, i2 = cKDTree(xs).query(tgt)
                keep = ~on_rim[pos][i2]            # target points nearest a cut lie past it: not the model's
                d2, i2, near = d2[keep], i2[keep], tgt[keep]
                for k in range(3):
                    acc[:, k] += np.bincount(i2, weights=near[:, k], minlength=len(xs))
                cnt += np.bincount(i2, minlength=len(xs))
                dist = 0.5 * (dist + float(d2.mean()))
            virtual[pos] = acc / cnt[:, None]
            dists.append((dist, len(xs)))
        history.append(dists[0][0] if len(dists) == 1 else sum(d * n for d, n in dists) / sum(n for _, n in dists))
        if len(history) > 1 and abs(history[-2] - history[-1]) <= tol * max(history[-2], 1e-12):
            converged = True
            break
        rot, trans, _ = procrustes_align(x, virtual)
        in_model_frame = (virtual - trans) @ rot
        b = fit_shape(model, in_model_frame, names, reg_weight, form, weighted, c).b
        x = model.instance(b)[rows]
    pts = model.instance(b) @ rot.T + trans
    return PoseShapeFit(b, rot, trans, pts, history, it, converged, tuple(names))
