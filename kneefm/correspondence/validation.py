"""Input checks shared by the correspondence solvers: spectra, descriptors, point maps.

Every check raises :class:`~kneefm.errors.KneeFMError` (a ``ValueError``) naming the input and
what is wrong, so that a bad mesh or descriptor never surfaces as a deep linear-algebra traceback.
"""

from __future__ import annotations

import numpy as np

from kneefm.errors import KneeFMError
from kneefm.geometry.shape import Shape


def _where(shape: Shape) -> dict:
    return {"subject": shape.subject_id or None, "structure": shape.structure or None}


def check_spectrum(shape: Shape, k: int, role: str = "shape") -> None:
    """Refuse a spectrum that cannot carry a functional map of size ``k``.

    * fewer than ``k`` eigenpairs, or ``k`` not smaller than the vertex count;
    * more than one (numerically) zero eigenvalue, ``#{lambda_i < 1e-8 * lambda_max} > 1``: the mesh
      is disconnected, each component has its own constant eigenfunction, and any rotation of the
      zero eigenspace is an equally good functional map (the map between components is undefined);
    * non-finite eigenpairs.
    """
    evals = np.asarray(shape.evals)
    if evals.ndim != 1 or shape.evecs.ndim != 2 or shape.evecs.shape != (shape.n_verts, evals.shape[0]):
        raise KneeFMError(f"{role}: evecs {shape.evecs.shape} / evals {evals.shape} do not match "
                          f"{shape.n_verts} vertices", **_where(shape))
    if not 1 <= k <= evals.shape[0]:
        raise KneeFMError(f"{role}: functional map size k={k} needs 1 <= k <= {evals.shape[0]} "
                          "(the number of eigenpairs computed for this shape)", **_where(shape))
    if k >= shape.n_verts:
        raise KneeFMError(f"{role}: k={k} eigenfunctions requested on a mesh of only {shape.n_verts} "
                          "vertices", **_where(shape))
    if not (np.all(np.isfinite(evals)) and np.all(np.isfinite(shape.evecs[:, :k]))):
        raise KneeFMError(f"{role}: eigenpairs contain NaN or inf", **_where(shape))
    lam_max = float(np.max(np.abs(evals)))
    n_zero = int(np.sum(evals < 1e-8 * lam_max))
    if n_zero > 1:
        raise KneeFMError(
            f"{role}: the Laplace–Beltrami spectrum has {n_zero} zero eigenvalues, so the mesh has "
            f"{n_zero} connected components and the functional map between the zero eigenspaces is "
            "undefined; keep the largest component before matching", **_where(shape))


def check_descriptors(F: np.ndarray | None, shape: Shape, role: str = "descriptor") -> np.ndarray:
    """Return ``F`` as a float64 ``(n, q)`` array after checking rows, finiteness and variation.

    Shapes:
        F: (n,) or (n, q) with n = ``shape.n_verts``.
    """
    if F is None:
        raise KneeFMError(f"{role}: descriptors are required by this matcher but None was given",
                          **_where(shape))
    F = np.asarray(F, dtype=np.float64)
    if F.ndim == 1:
        F = F[:, None]
    if F.ndim != 2:
        raise KneeFMError(f"{role}: expected an (n, q) array, got shape {F.shape}", **_where(shape))
    if F.shape[0] != shape.n_verts:
        raise KneeFMError(f"{role}: {F.shape[0]} rows but the mesh has {shape.n_verts} vertices "
                          "(descriptors computed on another mesh?)", **_where(shape))
    bad = ~np.isfinite(F)
    if bad.any():
        rows = np.unique(np.nonzero(bad)[0])
        raise KneeFMError(f"{role}: {len(rows)} vertices have NaN/inf descriptors (first: {rows[:5].tolist()}); "
                          "typically a neighbourhood radius too small to contain enough neighbours",
                          **_where(shape))
    if F.shape[1] == 0 or np.all(np.ptp(F, axis=0) == 0):
        raise KneeFMError(f"{role}: descriptors are constant over the mesh and carry no information",
                          **_where(shape))
    return F


def check_pointmap(t2s: np.ndarray, n_src: int, n_dst: int, name: str = "t2s") -> np.ndarray:
    """Return a point map as int64 ``(n_src,)`` with values in ``[0, n_dst)``."""
    t2s = np.asarray(t2s)
    if t2s.shape != (n_src,):
        raise KneeFMError(f"point map {name}: expected shape ({n_src},) (one entry per source vertex), "
                          f"got {t2s.shape}")
    if not np.issubdtype(t2s.dtype, np.integer):
        raise KneeFMError(f"point map {name}: expected integer vertex indices, got dtype {t2s.dtype}")
    if n_src and (t2s.min() < 0 or t2s.max() >= n_dst):
        raise KneeFMError(f"point map {name}: indices must lie in [0, {n_dst}), got "
                          f"[{t2s.min()}, {t2s.max()}]")
    return t2s.astype(np.int64, copy=False)
