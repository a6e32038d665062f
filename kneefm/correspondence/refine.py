"""Refinement of a functional map by alternating with point maps.

Direction: ``C = C_{src->dst}`` (k_dst, k_src); returned point maps are ``t2s`` (n_src,) into dst.
Both methods alternate the two conversions of :mod:`kneefm.correspondence.pointmap`.

* ICP on functional maps (Ovsjanikov et al. 2012, Sec. 6.1): with the current ``C``,
  ``t2s = argmin_j ||Phi_src[i] − (Phi_dst C)[j]||``; then the orthogonal ``C`` best aligning the
  embeddings at those pairs, ``argmin_{CᵀC=I} Σ_i m_i ||Phi_dst[t2s_i] C − Phi_src[i]||²`` — an
  area-weighted orthogonal Procrustes problem whose solution is the polar factor of
  ``Phi_dst[t2s]ᵀ M_src Phi_src``, i.e. the nearest orthogonal matrix to
  :func:`~kneefm.correspondence.pointmap.fmap_from_pointmap`. Stops when ``t2s`` stops changing, or
  when it repeats an earlier one (a cycle), with the ``C`` that the full ``n_iter`` iterations would
  end on (exact: the iteration is a deterministic recursion).
* ZoomOut (Melzi et al. 2019): the same alternation without the orthogonal projection, growing
  the spectral size by ``step`` per iteration from ``C``'s size (or ``k_start``) to ``k_max``. The
  spectral up-sampling makes the map progressively higher-frequency and fixes errors that a
  fixed-size ICP cannot.

Near-degenerate eigenvalues: ICP's orthogonal update can rotate inside a nearly repeated
eigenspace, so the mixing of such eigenvectors between shapes is corrected here as well.
Optional ``extra_src`` / ``extra_dst`` channels are appended to the embeddings in every
point-map step (extrinsic orientation prior, see :mod:`kneefm.correspondence.orientation`).
"""

from __future__ import annotations

import collections
import hashlib

import numpy as np

from kneefm.correspondence.fmap_solvers import nearest_orthogonal
from kneefm.correspondence.pointmap import (nearest_neighbours, pointmap_from_fmap, subset_embedding,
                                            weighted_source_basis)
from kneefm.correspondence.validation import check_spectrum
from kneefm.errors import KneeFMError
from kneefm.geometry.sampling import farthest_point_indices
from kneefm.geometry.shape import Shape


def sample_vertices(shape: Shape, n_samples: int | None) -> np.ndarray | None:
    """Sorted indices of a farthest-point sample of ``min(n, n_samples)`` vertices, or None for all.

    Keyed on the geometry (:func:`~kneefm.geometry.sampling.farthest_point_indices`), not on the
    vertex order: a rigidly moved or relabelled copy of a shape yields the same surface points, so
    the refined map moves with the shape. (A random subset of indices did not: the refinement then
    settled elsewhere, 0.4-2.7 mm mean on phantom plates.) It also covers the surface more evenly
    than a random subset, which the area-weighted quadrature of ``C`` prefers.
    """
    if n_samples is None or n_samples >= shape.n_verts:
        return None
    if n_samples < 1:
        raise KneeFMError(f"n_samples must be >= 1, got {n_samples}")
    verts = np.ascontiguousarray(shape.verts, dtype=np.float64)
    # a pair's stages (refinement, initial map, fit) share the template's sample
    return _memoised(_SAMPLE_CACHE, _content_key(verts) + (int(n_samples),),
                     lambda: np.sort(farthest_point_indices(verts, int(n_samples))))


def _content_key(*arrays: np.ndarray) -> tuple:
    """A memo key of arrays' contents: a 16-byte digest of their bytes and their shapes."""
    h = hashlib.blake2b(digest_size=16)
    for part in arrays:
        h.update(part.tobytes())
    return (h.digest(), *(part.shape for part in arrays))


def _memoised(cache: "collections.OrderedDict[tuple, np.ndarray]", key: tuple, compute, size: int = 32) -> np.ndarray:
    """A copy of ``cache[key]``, computed by ``compute()`` when absent; the ``size`` most recently
    used entries are kept (a caller's write to the copy never reaches the memo)."""
    if key not in cache:
        cache[key] = compute()
        while len(cache) > size:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return cache[key].copy()


#: memo of :func:`sample_vertices`, keyed on the vertex positions' content and the sample size
_SAMPLE_CACHE: "collections.OrderedDict[tuple, np.ndarray]" = collections.OrderedDict()


def sample_cell_areas(shape: Shape, samples: np.ndarray | None) -> np.ndarray | None:
    """Quadrature weights of a vertex sample: the area of each sample's Voronoi cell on the surface
    (the summed vertex areas of the vertices nearest to it), ``(len(samples),)``, summing to the
    shape's area. A farthest-point sample is spread evenly over the surface, not over the vertices,
    so its own vertex areas would weight it wrongly where the mesh density varies."""
    if samples is None:
        return None
    verts = np.ascontiguousarray(shape.verts, dtype=np.float64)
    mass = np.ascontiguousarray(shape.vertex_areas, dtype=np.float64)
    samples = np.ascontiguousarray(samples, dtype=np.int64)

    def cells():
        from scipy.spatial import cKDTree

        nearest = cKDTree(verts[samples]).query(verts)[1]
        return np.bincount(nearest, weights=mass, minlength=len(samples))

    return _memoised(_CELL_CACHE, _content_key(verts, mass, samples), cells)


#: memo of :func:`sample_cell_areas`, keyed on the content of the geometry and the sample (so it also
#: holds across the tasks of a worker process, whose shapes arrive as new objects): the template's
#: cells serve every subject of a run, and the orientation prior's two candidates share the subject's
_CELL_CACHE: "collections.OrderedDict[tuple, np.ndarray]" = collections.OrderedDict()


class _SampledAlternation:
    """The two conversions of a refinement on fixed query (source) and candidate (destination)
    vertex subsets, with everything independent of ``C`` formed once per refinement: the source
    embedding rows ``[Phi_src[sub_src, :k], e_src[sub_src]]``, the destination rows
    ``Phi_dst[sub_dst]`` and ``e_dst[sub_dst]``, and the quadrature ``M Phi_src[sub_src]``. The same
    numbers as :func:`~kneefm.correspondence.pointmap.pointmap_from_fmap` /
    :func:`~kneefm.correspondence.pointmap.fmap_from_pointmap` on those subsets (rows are
    selected before, not after, the products; tests compare), without forming the full
    ``Phi_dst C`` or re-validating the spectra in every iteration. Inputs are validated by the
    caller's first :func:`~kneefm.correspondence.pointmap.pointmap_from_fmap` on the same arguments.
    """

    def __init__(self, shape_src: Shape, shape_dst: Shape, k_src: int, extra_src, extra_dst,
                 sub_src: np.ndarray | None, sub_dst: np.ndarray | None, weights: np.ndarray | None):
        self.rows_src = slice(None) if sub_src is None else sub_src
        self.sub_dst = sub_dst
        rows_dst = slice(None) if sub_dst is None else sub_dst
        self.evecs_src, self.evecs_dst = shape_src.evecs, shape_dst.evecs
        self.extra_src = None if extra_src is None else np.asarray(extra_src, dtype=np.float64)
        self.phi_dst = shape_dst.evecs[rows_dst]                                # (n_dst', K_dst)
        self.extra_dst = None if extra_dst is None else np.asarray(extra_dst, dtype=np.float64)[rows_dst]
        self.quadrature = weighted_source_basis(shape_src, k_src, sub_src, weights)  # (n_src', k_src)
        self._queries: dict[int, np.ndarray] = {}

    def pointmap(self, C: np.ndarray) -> np.ndarray:
        """``t2s`` of the source subset into destination vertices (full indices), (n_src',)."""
        k_dst, k_src = C.shape
        if k_src not in self._queries:
            self._queries[k_src] = subset_embedding(self.evecs_src, self.extra_src, self.rows_src, k_src)
        idx = nearest_neighbours(subset_embedding(self.phi_dst, self.extra_dst, slice(None), k_dst, C),
                                 self._queries[k_src])
        return idx if self.sub_dst is None else self.sub_dst[idx]

    def fmap(self, t2s: np.ndarray, k_src: int, k_dst: int) -> np.ndarray:
        """``C_{src->dst}`` (k_dst, k_src) of the subset's matches ``t2s`` (full destination indices)."""
        return self.evecs_dst[t2s, :k_dst].T @ self.quadrature[:, :k_src]


def iterate_to_cycle(step, C0, t2s0: np.ndarray, n_iter: int):
    """``(C_n, t2s_n)`` of the recursion ``(C_m, t2s_m) = step(t2s_{m−1})`` after ``n = n_iter`` steps.

    ``step`` is deterministic, so once ``t2s_it`` equals an earlier ``t2s_j`` the sequence is
    periodic from ``j`` on with period ``p = it − j`` (``p = 1``: a fixed point) and the state after
    ``n`` steps is the stored one of the same phase, ``m = j + 1 + (n − 1 − j) mod p``: the loop
    stops there with the result of all ``n`` steps, exactly (not an approximation).

    Shapes:
        t2s: (n_src',) int arrays compared with ``np.array_equal``; ``C`` is carried through.
    """
    history, Cs = [np.asarray(t2s0)], [C0]
    for it in range(1, int(n_iter) + 1):
        C, t2s = step(history[-1])
        Cs.append(C)
        j = next((j for j in range(len(history) - 1, -1, -1) if np.array_equal(history[j], t2s)), None)
        if j is not None:
            m = j + 1 + (int(n_iter) - 1 - j) % (it - j)
            return Cs[m], (t2s if m == it else history[m])
        history.append(t2s)
    return Cs[-1], history[-1]


def icp_refine(C: np.ndarray, shape_src: Shape, shape_dst: Shape, n_iter: int = 10,
               extra_src: np.ndarray | None = None, extra_dst: np.ndarray | None = None,
               n_samples: int | None = 1000, final_src: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Ovsjanikov 2012 ICP refinement of ``C_{src->dst}``; returns ``(C, t2s)``.

    The iterations use a farthest-point sample (:func:`sample_vertices`) of ``n_samples`` source
    (queries) and ``2 n_samples`` destination (candidates) vertices: ``C`` has only ``k_dst · k_src`` entries, and the integral
    defining it is estimated well from ~1000 points (area-weighted quadrature), at a fraction of the
    nearest-neighbour cost. The final point map uses all vertices (``final_src``: of these source
    vertices only, against all destination vertices). ``n_samples=None``: all vertices.

    Shapes:
        C: (k_dst, k_src) -> C: (k_dst, k_src) with orthonormal columns, t2s: (n_src,) int64
        (``(len(final_src),)`` with ``final_src``).
    """
    C = np.asarray(C, dtype=np.float64)
    k_dst, k_src = C.shape
    n_iter = int(n_iter)
    sub_src = sample_vertices(shape_src, n_samples)
    sub_dst = sample_vertices(shape_dst, None if n_samples is None else 2 * n_samples)
    weights = sample_cell_areas(shape_src, sub_src)
    t2s = pointmap_from_fmap(C, shape_src, shape_dst, extra_src, extra_dst, sub_src, sub_dst)   # validates
    steps = _SampledAlternation(shape_src, shape_dst, k_src, extra_src, extra_dst, sub_src, sub_dst, weights)

    def step(t2s):
        C = nearest_orthogonal(steps.fmap(t2s, k_src, k_dst))
        return C, steps.pointmap(C)

    C, t2s = iterate_to_cycle(step, C, t2s, n_iter)
    return C, final_pointmap(C, t2s, shape_src, shape_dst, extra_src, extra_dst, sub_src, sub_dst, final_src)


def final_pointmap(C: np.ndarray, t2s: np.ndarray, shape_src: Shape, shape_dst: Shape, extra_src, extra_dst,
                   sub_src: np.ndarray | None, sub_dst: np.ndarray | None,
                   final_src: np.ndarray | None) -> np.ndarray:
    """The point map a refinement returns from its last ``C``: of every source vertex (or of the
    ``final_src`` ones) against every destination vertex; the iterations' own ``t2s`` (of the
    ``sub_src`` rows into the ``sub_dst`` candidates) when those were already all vertices.

    Shapes: t2s (len(sub_src) or n_src,) -> (n_src,) or (len(final_src),) int64."""
    if sub_src is None and sub_dst is None:
        return t2s if final_src is None else t2s[np.asarray(final_src, dtype=np.int64)]
    return pointmap_from_fmap(C, shape_src, shape_dst, extra_src, extra_dst, final_src)


def zoomout_refine(C: np.ndarray, shape_src: Shape, shape_dst: Shape, k_max: int | None = None,
                   step: int = 1, k_start: int | None = None, n_iter: int = 0,
                   extra_src: np.ndarray | None = None, extra_dst: np.ndarray | None = None,
                   n_samples: int | None = 1000, final_src: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """ZoomOut refinement of ``C_{src->dst}``; returns ``(C, t2s)``.

    Sizes grow ``k -> k + step`` (both sides) from ``k_start`` (default: ``C``'s size; a larger
    ``C`` is truncated to its upper-left block) to ``k_max`` (default: the smaller number of
    eigenpairs of the two shapes); then ``n_iter`` further iterations at ``k_max``, which stop as
    soon as the point map repeats (:func:`iterate_to_cycle`: the result of all ``n_iter``, exactly).
    Intermediate iterations are sub-sampled as in :func:`icp_refine`; the last point map uses all
    vertices (or the source vertices ``final_src``, against all destination vertices).

    Shapes:
        C: (k_dst, k_src) -> C: (k_max, k_max), t2s: (n_src,) int64 (``(len(final_src),)``).
    """
    C = np.asarray(C, dtype=np.float64)
    if step < 1:
        raise KneeFMError(f"ZoomOut step must be >= 1, got {step}")
    if k_max is None:
        k_max = min(shape_src.k, shape_dst.k)
    if k_start is not None:
        C = C[:k_start, :k_start]
    k_dst, k_src = C.shape
    if k_max < max(k_dst, k_src):
        raise KneeFMError(f"ZoomOut k_max={k_max} is smaller than the initial map size {C.shape}")
    sizes = list(range(min(k_src, k_dst) + step, k_max + 1, step))
    if not sizes or sizes[-1] != k_max:
        sizes.append(k_max)
    sub_src = sample_vertices(shape_src, n_samples)
    sub_dst = sample_vertices(shape_dst, None if n_samples is None else 2 * n_samples)
    weights = sample_cell_areas(shape_src, sub_src)
    t2s = pointmap_from_fmap(C, shape_src, shape_dst, extra_src, extra_dst, sub_src, sub_dst)   # validates
    check_spectrum(shape_src, k_max, role="source")
    check_spectrum(shape_dst, k_max, role="destination")
    steps = _SampledAlternation(shape_src, shape_dst, k_max, extra_src, extra_dst, sub_src, sub_dst, weights)
    def step_at(k, t2s):
        C = steps.fmap(t2s, k, k)
        return C, steps.pointmap(C)

    for k in sizes:
        C, t2s = step_at(k, t2s)
    # the iterations at k_max are a deterministic recursion of t2s, as ICP's: exact early exit
    C, t2s = iterate_to_cycle(lambda t2s: step_at(k_max, t2s), C, t2s, int(n_iter))
    return C, final_pointmap(C, t2s, shape_src, shape_dst, extra_src, extra_dst, sub_src, sub_dst, final_src)


REFINEMENTS = ("icp", "zoomout", "none")


def refine(C: np.ndarray, shape_src: Shape, shape_dst: Shape, method: str = "icp", n_iter: int = 10,
           extra_src: np.ndarray | None = None, extra_dst: np.ndarray | None = None, **params
           ) -> tuple[np.ndarray, np.ndarray]:
    """Refine ``C_{src->dst}`` by ``method`` in ``("icp", "zoomout", "none")``; returns ``(C, t2s)``.

    ``n_iter`` is the ICP iteration cap, or for ZoomOut the extra iterations at ``k_max``;
    ``params`` go to the method (``n_samples``, ``final_src``; ZoomOut also ``k_max``, ``step``,
    ``k_start``); ``final_src``: the source vertices whose matches are returned (None: all).

    Shapes:
        C: (k_dst, k_src) -> (C', t2s (n_src,) or (len(final_src),) int64 into dst).
    """
    if method == "icp":
        unknown = set(params) - {"n_samples", "final_src"}
        if unknown:
            raise KneeFMError(f"ICP refinement does not take parameters {sorted(unknown)}")
        return icp_refine(C, shape_src, shape_dst, n_iter, extra_src, extra_dst, **params)
    if method == "zoomout":
        return zoomout_refine(C, shape_src, shape_dst, n_iter=n_iter, extra_src=extra_src,
                              extra_dst=extra_dst, **params)
    if method == "none":
        return np.asarray(C, float), pointmap_from_fmap(C, shape_src, shape_dst, extra_src, extra_dst,
                                                        params.get("final_src"))
    raise KneeFMError(f"unknown refinement {method!r}; choose one of {REFINEMENTS}")
