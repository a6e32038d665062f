"""Training pairs for FMNet: per-shape preparation, a seeded pair dataset and its collate.

Sampling design (why the loss needs only per-shape anchor geodesics):

- Each shape keeps a fixed set of ``a`` *anchor* vertices (farthest-point sampling, ~1K) and
  their heat-method geodesics to every vertex, ``D (a, n)`` float32 (computed once, cached).
- An item is an ordered pair (source i, target j) with a point map ``maps[(i, j)]`` giving, for
  every source vertex ``x``, its (pseudo-)ground-truth match ``y*(x)`` on the target
  (``-1`` = no match). Each item draws ``n_samples`` (~1K) matched source vertices ``x``.
- The soft correspondence is evaluated on target rows = the target's anchors and columns = the
  sampled source vertices, so the geodesic weight ``d_Y(anchor, y*(x)) = D_j[anchor, y*(x)]``
  is a column gather of the target's anchor matrix: ``geodesics = D_j[:, y*] (a, s)``.
- Vertices the extractor sees (``vertex_subset``):

  * ``False``: descriptors, eigenvectors and masses of *all* vertices travel with the item; the
    spectral projection ``Phi^T M F`` uses the full mass (exact quadrature, identical to test
    time). Mesh GNNs need this (they need the whole graph).
  * ``True`` (Litany et al.'s training): only the source's sampled vertices and the target's
    anchors travel, with quadrature weights, so a per-vertex extractor runs on ``s + a`` instead
    of ``n_i + n_j`` vertices (4x fewer at ~4K-vertex meshes and 1K samples / anchors). Source
    samples are uniform random, weighted ``w_v = m_v * area / sum_samples m`` (self-normalised
    Monte-Carlo quadrature of ``<f, phi>``); anchors are farthest-point samples, weighted by the
    area of their Voronoi cells (the lumped masses of the vertices nearest to each anchor).
    ``Phi^T W F`` then estimates ``Phi^T M F``: within a few % on the anchors for smooth fields;
    one draw of random samples has a Monte-Carlo error of order ``sqrt(k / s)`` in the
    coefficients, averaged out over the draws of training (both tested). ``src_samples`` /
    ``tgt_anchors`` index into the subset. Validation and test time use every vertex.

Reproducibility: item ``index`` encodes ``(epoch, pair) = divmod(index, n_pairs)`` and draws its
samples from ``numpy.random.default_rng([seed, epoch, pair])``; :class:`PairSampler` yields
``epoch * n_pairs + pair`` indices (Lightning calls its ``set_epoch``), so each epoch sees new
samples and every worker process reproduces them without shared state.

Batching: shapes have different vertex counts. :func:`collate_pairs` concatenates the vertices
of all shapes of a batch (PyG style, with ``*_batch`` vectors and offset edge indices) for the
extractor, and pads eigenvectors / mass (zero mass on padding) for the batched projection.
``n_samples`` and the anchor count are the same for every shape, so those stack directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Mapping, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from kneefm.cache import cached_npz, content_hash
from kneefm.errors import KneeFMError
from kneefm.geometry.mesh_ops import mesh_edges
from kneefm.geometry.shape import Shape
from kneefm.parallel import parallel_map
from kneefm.progress import progress


def farthest_point_anchors(verts: np.ndarray, n_anchors: int, seed: int = 0) -> np.ndarray:
    """Greedy farthest-point sampling (Euclidean) of ``n_anchors`` vertices, random start.

    Spreads anchors evenly over the surface, so sums over anchors approximate surface integrals.

    Shapes:
        verts (n, 3) -> (min(n_anchors, n),) int64, distinct
    """
    n = len(verts)
    m = min(int(n_anchors), n)
    if m < 1:
        raise KneeFMError(f"n_anchors must be >= 1, got {n_anchors}")
    out = np.empty(m, dtype=np.int64)
    out[0] = np.random.default_rng(seed).integers(n)
    dist = np.linalg.norm(verts - verts[out[0]], axis=1)
    for i in range(1, m):
        out[i] = int(np.argmax(dist))
        np.minimum(dist, np.linalg.norm(verts - verts[out[i]], axis=1), out=dist)
    return out


def anchor_geodesics(shape: Shape, n_anchors: int = 1000, seed: int = 0, cache_dir=None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Anchors by farthest-point sampling and their heat-method geodesics to every vertex, cached
    in ``cache_dir`` by a hash of the mesh and parameters.

    Shapes: -> anchors (a,) int64, geodesics (a, n) float32 mm.
    """
    from kneefm.geometry.geodesics import GeodesicSolver

    def compute() -> dict[str, np.ndarray]:
        anchors = farthest_point_anchors(shape.verts, n_anchors, seed)
        geo = GeodesicSolver(shape.verts, shape.faces).distances(anchors)
        return {"anchors": anchors, "geodesics": geo.astype(np.float32)}

    key = "anchor_geodesics_v2_" + content_hash(shape.verts, shape.faces, int(n_anchors), int(seed))
    hit = cached_npz(cache_dir, key, compute, required=("anchors", "geodesics"))
    return hit["anchors"], hit["geodesics"]


@dataclass
class PreparedShape:
    """One training shape ready for FMNet.

    Shapes:
        shape: Shape with n vertices and k eigenpairs; descriptor (n, d) float32;
        anchors (a,) int64; anchor_geodesics (a, n) float32 mm, row r = geodesics from anchors[r].
    """

    shape: Shape
    descriptor: np.ndarray
    anchors: np.ndarray
    anchor_geodesics: np.ndarray

    def __post_init__(self):
        n = self.shape.n_verts
        self.descriptor = np.asarray(self.descriptor, dtype=np.float32)
        self.anchors = np.asarray(self.anchors, dtype=np.int64)
        self.anchor_geodesics = np.asarray(self.anchor_geodesics, dtype=np.float32)
        where = dict(subject=self.shape.subject_id or None, structure=self.shape.structure or None)
        if self.descriptor.ndim != 2 or self.descriptor.shape[0] != n:
            raise KneeFMError(f"descriptor must be (n={n}, d), got {self.descriptor.shape}", **where)
        if not np.all(np.isfinite(self.descriptor)):
            raise KneeFMError("descriptor contains NaN or inf", **where)
        if self.anchors.ndim != 1 or self.anchors.size == 0 or self.anchors.min() < 0 or self.anchors.max() >= n:
            raise KneeFMError(f"anchors must be a non-empty (a,) vector of vertex indices < {n}", **where)
        if self.anchor_geodesics.shape != (len(self.anchors), n):
            raise KneeFMError(f"anchor_geodesics must be (a={len(self.anchors)}, n={n}), "
                              f"got {self.anchor_geodesics.shape}", **where)

    @classmethod
    def build(cls, shape: Shape, descriptor: np.ndarray, n_anchors: int = 1000, seed: int = 0,
              cache_dir=None) -> "PreparedShape":
        """Anchors and their geodesics (:func:`anchor_geodesics`, cached) around ``descriptor``."""
        return cls(shape, descriptor, *anchor_geodesics(shape, n_anchors, seed, cache_dir))


def voronoi_weights(verts: np.ndarray, vertex_areas: np.ndarray, sites: np.ndarray) -> np.ndarray:
    """Quadrature weights of ``sites`` (vertex indices): the summed lumped mass of the vertices
    whose nearest site (Euclidean) each one is. Sums to the total area.

    Shapes:
        verts (n, 3), vertex_areas (n,), sites (a,) -> (a,) float64
    """
    from scipy.spatial import cKDTree

    owner = cKDTree(verts[sites]).query(verts)[1]
    return np.bincount(owner, weights=vertex_areas, minlength=len(sites))


def writable_tensor(array: np.ndarray, dtype: torch.dtype | None = None) -> torch.Tensor:
    """``torch.as_tensor`` of ``array``, copied first when it is read-only.

    Arrays handed to joblib workers arrive there as read-only memory maps and come back as
    read-only views (a worker's descriptors, a prepared shape's arrays); a tensor sharing such
    memory could be written through, which torch warns about. Writable arrays are not copied.
    """
    array = np.asarray(array)
    return torch.as_tensor(array if array.flags.writeable else array.copy(), dtype=dtype)


def shape_tensors(shape: Shape, descriptor: np.ndarray, k: int | None = None) -> dict[str, torch.Tensor]:
    """Float32 tensors of one shape for FMNet: ``feat (n,d)``, ``evecs (n,k)``, ``mass (n,)``,
    ``verts (n,3)``, ``edge_index (2,E)`` (mesh edges in both directions)."""
    k = shape.k if k is None else int(k)
    if shape.k < k:
        raise KneeFMError(f"shape has {shape.k} eigenpairs, {k} needed", subject=shape.subject_id or None,
                          structure=shape.structure or None)
    descriptor = np.asarray(descriptor)
    if descriptor.ndim != 2 or descriptor.shape[0] != shape.n_verts:
        raise KneeFMError(f"descriptor must be (n={shape.n_verts}, d), got {descriptor.shape}",
                          subject=shape.subject_id or None, structure=shape.structure or None)
    edges = mesh_edges(shape.faces)
    edge_index = np.concatenate([edges, edges[:, ::-1]], axis=0).T
    return {
        "feat": writable_tensor(descriptor, dtype=torch.float32),
        "evecs": writable_tensor(shape.evecs[:, :k], dtype=torch.float32),
        "mass": writable_tensor(shape.vertex_areas, dtype=torch.float32),
        "verts": writable_tensor(shape.verts, dtype=torch.float32),
        "edge_index": torch.as_tensor(np.ascontiguousarray(edge_index), dtype=torch.long),
    }


class PairDataset(Dataset):
    """Ordered shape pairs with sampled ground-truth-matched source vertices.

    ``maps[(i, j)]`` (n_i,) int: vertex of shape j matched to each vertex of shape i (``-1``:
    none) — ICP pseudo-ground truth or true maps, whichever dict is passed. ``true_maps`` (same
    layout, optional) adds ``true_points`` for error reporting in mm. ``pairs`` restricts the
    items to a subset of the keys (e.g. held-out pairs); default: all keys with ``i != j``.
    ``vertex_subset``: items carry only the sampled source vertices and the target anchors, with
    quadrature weights as ``*_mass`` (module docstring); per-vertex extractors only.

    An item (dict of tensors) for pair (i -> j), s = n_samples, a = anchors of j:
        src_feat (n_i, d), src_evecs (n_i, k), src_mass (n_i,), src_verts (n_i, 3), src_edge_index (2, E_i),
        tgt_* likewise for j, src_samples (s,) source vertex indices, tgt_anchors (a,),
        (``vertex_subset``: src_* have s rows, tgt_* have a rows, src_edge_index / tgt_edge_index
        are empty, src_samples = arange(s), tgt_anchors = arange(a); *_mass are the weights),
        true_match (s,) target vertex indices y*(x), geodesics (a, s) = D_j[:, y*],
        pair (2,) = (i, j), and with ``true_maps``: true_points (s, 3) target mm.
    """

    def __init__(self, shapes: Sequence[PreparedShape], maps: Mapping[tuple[int, int], np.ndarray],
                 n_samples: int = 1000, k: int | None = None, seed: int = 0,
                 true_maps: Mapping[tuple[int, int], np.ndarray] | None = None,
                 pairs: Sequence[tuple[int, int]] | None = None, vertex_subset: bool = False):
        if len(shapes) == 0:
            raise KneeFMError("PairDataset needs at least one prepared shape")
        if n_samples < 1:
            raise KneeFMError(f"n_samples must be >= 1, got {n_samples}")
        self.shapes = list(shapes)
        self.k = min(p.shape.k for p in self.shapes) if k is None else int(k)
        self.n_samples, self.seed = int(n_samples), int(seed)
        self.pairs = [tuple(map(int, p)) for p in (pairs if pairs is not None else sorted(maps))
                      if p[0] != p[1]]
        if not self.pairs:
            raise KneeFMError("PairDataset has no ordered pairs (i, j) with i != j")
        self.maps = {p: self._checked_map(maps, p, "maps") for p in self.pairs}
        self.true_maps = None if true_maps is None else {p: self._checked_map(true_maps, p, "true_maps")
                                                          for p in self.pairs}
        dims = {p.descriptor.shape[1] for p in self.shapes}
        if len(dims) > 1:
            raise KneeFMError(f"all descriptors must have the same dimension, got {sorted(dims)}")
        self.tensors = [shape_tensors(p.shape, p.descriptor, self.k) for p in self.shapes]
        self.geodesics = [writable_tensor(p.anchor_geodesics) for p in self.shapes]
        self.vertex_subset = bool(vertex_subset)
        self.anchor_weights = [torch.as_tensor(voronoi_weights(p.shape.verts, p.shape.vertex_areas, p.anchors),
                                               dtype=torch.float32) for p in self.shapes] if self.vertex_subset else None
        self.candidates = {p: np.flatnonzero(self.maps[p] >= 0) for p in self.pairs}
        for p, cand in self.candidates.items():
            if cand.size == 0:
                raise KneeFMError(f"map {p} matches no source vertex")

    def _checked_map(self, maps, pair, name: str) -> np.ndarray:
        i, j = pair
        if not (0 <= i < len(self.shapes) and 0 <= j < len(self.shapes)):
            raise KneeFMError(f"{name} key {pair} refers to a shape index outside [0, {len(self.shapes)})")
        if pair not in maps:
            raise KneeFMError(f"{name} has no point map for pair {pair}")
        m = np.asarray(maps[pair], dtype=np.int64)
        n_i, n_j = self.shapes[i].shape.n_verts, self.shapes[j].shape.n_verts
        if m.shape != (n_i,) or m.max(initial=-1) >= n_j or m.min(initial=0) < -1:
            raise KneeFMError(f"{name}[{pair}] must be ({n_i},) with entries in [-1, {n_j}), "
                             f"got shape {m.shape}")
        return m

    def __len__(self) -> int:
        return len(self.pairs)

    def item(self, pair_index: int, epoch: int = 0) -> dict[str, torch.Tensor]:
        """The item of pair ``pair_index`` at ``epoch`` (deterministic in ``(seed, epoch, pair_index)``)."""
        i, j = self.pairs[pair_index]
        rng = np.random.default_rng([self.seed, int(epoch), int(pair_index)])
        cand = self.candidates[(i, j)]
        samples = rng.choice(cand, size=self.n_samples, replace=cand.size < self.n_samples)
        match = self.maps[(i, j)][samples]
        src, tgt = self.tensors[i], self.tensors[j]
        samples_t, match_t = torch.as_tensor(samples), torch.as_tensor(match)
        anchors_t = writable_tensor(self.shapes[j].anchors)
        if self.vertex_subset:
            mass = src["mass"][samples_t]
            out = self._subset("src", src, samples_t, mass * (src["mass"].sum() / mass.sum()))
            out.update(self._subset("tgt", tgt, anchors_t, self.anchor_weights[j]))
            out.update(src_samples=torch.arange(len(samples_t)), tgt_anchors=torch.arange(len(anchors_t)))
        else:
            out = {f"src_{key}": v for key, v in src.items()}
            out.update({f"tgt_{key}": v for key, v in tgt.items()})
            out.update(src_samples=samples_t, tgt_anchors=anchors_t)
        out.update(true_match=match_t, geodesics=self.geodesics[j][:, match_t], pair=torch.tensor([i, j]))
        if self.true_maps is not None:
            true = self.true_maps[(i, j)][samples]
            if np.any(true < 0):
                raise KneeFMError(f"true_maps[{(i, j)}] has no match for some sampled source vertices")
            out["true_points"] = tgt["verts"][torch.as_tensor(true)]
        return out

    @staticmethod
    def _subset(side: str, tensors: dict[str, torch.Tensor], index: torch.Tensor,
                weights: torch.Tensor) -> dict[str, torch.Tensor]:
        """Rows ``index`` of one shape's tensors, ``weights`` as its mass, no edges."""
        out = {f"{side}_{key}": tensors[key][index] for key in ("feat", "evecs", "verts")}
        out[f"{side}_mass"] = weights
        out[f"{side}_edge_index"] = torch.zeros((2, 0), dtype=torch.long)
        return out

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        epoch, pair_index = divmod(int(index), len(self.pairs))
        return self.item(pair_index, epoch)


class PairSampler(Sampler[int]):
    """Epoch-aware sampler for :class:`PairDataset`: yields ``epoch * n_pairs + pair`` so that
    samples change each epoch yet stay reproducible. Shuffles pairs with ``(seed, epoch)``;
    ``num_replicas`` / ``rank`` split the epoch between DDP processes (pass
    ``use_distributed_sampler=False`` to the Trainer then).
    """

    def __init__(self, n_pairs: int, shuffle: bool = True, seed: int = 0, num_replicas: int = 1, rank: int = 0):
        if n_pairs < 1 or num_replicas < 1 or not 0 <= rank < num_replicas:
            raise KneeFMError(f"bad PairSampler arguments n_pairs={n_pairs}, num_replicas={num_replicas}, rank={rank}")
        self.n_pairs, self.shuffle, self.seed = int(n_pairs), bool(shuffle), int(seed)
        self.num_replicas, self.rank, self.epoch = int(num_replicas), int(rank), 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return math.ceil(self.n_pairs / self.num_replicas)

    def __iter__(self) -> Iterator[int]:
        order = (np.random.default_rng([self.seed, self.epoch]).permutation(self.n_pairs) if self.shuffle
                 else np.arange(self.n_pairs))
        order = np.resize(order, len(self) * self.num_replicas)[self.rank::self.num_replicas]
        return iter((self.epoch * self.n_pairs + order).tolist())


def _pad_stack(tensors: list[torch.Tensor], n_max: int) -> torch.Tensor:
    out = tensors[0].new_zeros((len(tensors), n_max) + tuple(tensors[0].shape[1:]))
    for b, t in enumerate(tensors):
        out[b, : t.shape[0]] = t
    return out


def collate_pairs(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Batch pair items of different vertex counts.

    For side in (src, tgt), with n_b vertices in shape b, N = sum n_b, n_max = max n_b:
        {side}_feat (N, d) concatenated; {side}_batch (N,) shape of each vertex;
        {side}_flat (N,) index into a flattened (B * n_max) padded layout;
        {side}_edge_index (2, E) offset into the concatenation;
        {side}_evecs (B, n_max, k), {side}_mass (B, n_max) zero on padding,
        {side}_verts (B, n_max, 3), {side}_valid (B, n_max) bool, {side}_n (B,).
    Stacked: src_samples (B, s), tgt_anchors (B, a), true_match (B, s), geodesics (B, a, s),
    pair (B, 2), true_points (B, s, 3) when every item has it.
    """
    if not items:
        raise KneeFMError("collate_pairs got an empty batch")
    out: dict[str, torch.Tensor] = {}
    for side in ("src", "tgt"):
        counts = torch.tensor([it[f"{side}_feat"].shape[0] for it in items])
        n_max, offsets = int(counts.max()), torch.cumsum(counts, 0) - counts
        out[f"{side}_n"] = counts
        out[f"{side}_feat"] = torch.cat([it[f"{side}_feat"] for it in items])
        out[f"{side}_batch"] = torch.repeat_interleave(torch.arange(len(items)), counts)
        pos = torch.arange(int(counts.sum())) - offsets[out[f"{side}_batch"]]
        out[f"{side}_flat"] = out[f"{side}_batch"] * n_max + pos
        out[f"{side}_edge_index"] = torch.cat([it[f"{side}_edge_index"] + off for it, off in zip(items, offsets)], 1)
        for key in ("evecs", "mass", "verts"):
            out[f"{side}_{key}"] = _pad_stack([it[f"{side}_{key}"] for it in items], n_max)
        out[f"{side}_valid"] = torch.arange(n_max)[None, :] < counts[:, None]
    for key in ("src_samples", "tgt_anchors", "true_match", "geodesics", "pair", "true_points"):
        present = [key in it for it in items]
        if all(present):
            shapes = {tuple(it[key].shape) for it in items}
            if len(shapes) > 1:
                raise KneeFMError(f"cannot batch {key} of different shapes {sorted(shapes)} "
                                 "(use the same n_samples and anchor count for every shape)")
            out[key] = torch.stack([it[key] for it in items])
        elif any(present):
            raise KneeFMError(f"some items of the batch have {key} and others do not")
    return out


def prepare_training_shapes(shapes: list, descriptors: list, n_anchors: int, seed: int, cache_dir: Path,
                            n_jobs: int = 1, label: str = "anchor geodesics") -> list[PreparedShape]:
    """:meth:`PreparedShape.build` (anchors and their geodesics, cached) for every shape, in parallel."""
    results = parallel_map(PreparedShape.build,
                           ((s, d, n_anchors, seed, cache_dir) for s, d in zip(shapes, descriptors)), n_jobs)
    return list(progress(results, label, total=len(shapes)))
