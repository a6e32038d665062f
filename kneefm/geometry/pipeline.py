"""Label maps (or given surface meshes) -> cached :class:`Shape` records for many subjects and structures, in parallel.

A dataset of label maps is masked and meshed (:func:`kneefm.geometry.meshing.mask_to_mesh`); a
dataset of surfaces (one with a ``surface(subject, structure)`` method,
:class:`kneefm.data.meshes.MeshFolder`) skips meshing: its mesh is cleaned and decimated
(:func:`kneefm.geometry.build.surface_to_shape_mesh`). Either way :func:`make_shape` builds the
Laplacian, eigenpairs, normals and areas.

Each (subject, structure) shape is cached as ``<cache_dir>/shape_<structure>_<key>.npz`` with
``key = content_hash(dataset.source_key(subject, structure), meshing and spectral parameters)``
(the source key: the file's bytes, the structure, the label mapping, the knee side and whether it
is mirrored: :meth:`kneefm.data.folder.LabelMapFolder.source_key`): change the file or any
parameter and the shape is recomputed; delete the cache at any time. Files are written
atomically (see :mod:`kneefm.cache`). The parallel jobs are per subject
(:func:`prepare_subject_shapes`), so a subject's label map is read once for all its structures.

Every shape also carries its subject's knee anchor points (``Shape.anchor``: a sample of the FB
and TB surfaces, :mod:`kneefm.geometry.knee_anchor`), from which rigid alignments start
(:mod:`kneefm.correspondence.knee_frame`). They are cached per subject as
``<cache_dir>/shapes/anchor_<key>.npz``, ``key = content_hash(dataset.subject_key(subject), anchor
parameters)``: the whole subject, since the bones are not the structure's own source. A subject
without FB or TB (no such label configured, no such mesh file) has no anchor.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from kneefm.cache import cached_npz, content_hash
from kneefm.errors import KneeFMError
from kneefm.geometry.build import make_shape, surface_to_shape_mesh
from kneefm.geometry.knee_anchor import (ANCHOR_N_POINTS, ANCHOR_SPACING_MM, ANCHOR_STRUCTURES,
                                         anchor_points_from_masks, anchor_points_from_surfaces)
from kneefm.geometry.meshing import MeshingParams, mask_to_mesh
from kneefm.geometry.shape import Shape
from kneefm.geometry.shape_store import SHAPE_ARRAYS, ShapeStore
from kneefm.progress import progress

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ShapeParams:
    """Everything that determines a shape besides its label map."""

    meshing: MeshingParams = field(default_factory=MeshingParams)
    k: int = 35


def _shape_key(dataset, subject_id: str, structure: str, params: ShapeParams) -> str:
    return content_hash(*dataset.source_key(subject_id, structure), asdict(params))


def _shape_stem(dataset, subject_id: str, structure: str, params: ShapeParams) -> str:
    """The shape's cache file name without ``.npz`` (module docstring)."""
    return f"shape_{structure}_{_shape_key(dataset, subject_id, structure, params)}"


def compute_shape(dataset, subject_id: str, structure: str, params: ShapeParams,
                  read: Callable[[], object] | None = None) -> Shape:
    """Read, mask, mesh (or take the given surface) and decompose one structure of one subject (no cache).

    ``read``: returns the subject's label map (default ``dataset.read(subject_id)``); several
    structures of one subject share one read through it (:func:`prepare_shapes`).
    """
    surface = getattr(dataset, "surface", None)
    if surface is not None:
        verts, faces = surface_to_shape_mesh(*surface(subject_id, structure), params.meshing,
                                             path=dataset.mesh_path(subject_id, structure), structure=structure)
    else:
        label_map = dataset.read(subject_id) if read is None else read()
        mask = dataset.structure_mask(label_map, structure)
        verts, faces = mask_to_mesh(mask, label_map.affine, params.meshing, path=label_map.path, structure=structure)
    return make_shape(verts, faces, k=params.k, subject_id=subject_id, structure=structure)


def has_anchor_bones(dataset, subject_id: str) -> bool:
    """Whether the subject has every :data:`~kneefm.geometry.knee_anchor.ANCHOR_STRUCTURES`
    (``dataset.has_structure``: a mesh file of each, or a configured label value for each)."""
    has = getattr(dataset, "has_structure", None)
    return has is not None and all(has(subject_id, s) for s in ANCHOR_STRUCTURES)


def compute_anchor(dataset, subject_id: str, read: Callable[[], object] | None = None) -> np.ndarray | None:
    """The subject's knee anchor points ``(a, 3)`` world mm (no cache), or None without both bones
    (no such label or mesh configured; a bone absent from the label map or implausible, logged)."""
    if not has_anchor_bones(dataset, subject_id):
        return None
    surface = getattr(dataset, "surface", None)
    if surface is not None:
        return anchor_points_from_surfaces([surface(subject_id, s) for s in ANCHOR_STRUCTURES], ANCHOR_N_POINTS)
    label_map = dataset.read(subject_id) if read is None else read()
    try:
        masks = [dataset.structure_mask(label_map, s) for s in ANCHOR_STRUCTURES]
    except KneeFMError as exc:       # e.g. a map to predict missing structures from, without its bones
        log.warning("no knee anchor for subject %s (%s): its alignments start from the scanner frame", subject_id, exc)
        return None
    return anchor_points_from_masks(masks, label_map.affine, ANCHOR_N_POINTS, ANCHOR_SPACING_MM)


def prepare_anchor(dataset, subject_id: str, cache_dir: str | Path | None = None,
                   read: Callable[[], object] | None = None) -> np.ndarray | None:
    """:func:`compute_anchor`, from the per-subject cache when it is there (module docstring; a
    subject without anchor is cached as a (0, 3) array)."""
    if not has_anchor_bones(dataset, subject_id):
        return None
    key = content_hash(*dataset.subject_key(subject_id), "knee anchor", ANCHOR_STRUCTURES, ANCHOR_N_POINTS,
                       ANCHOR_SPACING_MM)

    def compute() -> dict[str, np.ndarray]:
        anchor = compute_anchor(dataset, subject_id, read)
        return {"anchor": np.zeros((0, 3)) if anchor is None else anchor}

    arrays = cached_npz(Path(cache_dir) / "shapes" if cache_dir else None, f"anchor_{key}", compute,
                        required=("anchor",))
    anchor = np.asarray(arrays["anchor"], dtype=np.float64)
    return anchor if len(anchor) else None


def prepare_shape(dataset, subject_id: str, structure: str, params: ShapeParams,
                  cache_dir: str | Path | None = None, read: Callable[[], object] | None = None,
                  anchor: Callable[[], np.ndarray | None] | None = None) -> Shape:
    """One shape, from the cache when it is there, with its subject's anchor points (``read``: see
    :func:`compute_shape`; ``anchor``: returns them, default :func:`prepare_anchor`)."""
    arrays = cached_npz(
        Path(cache_dir) / "shapes" if cache_dir else None, _shape_stem(dataset, subject_id, structure, params),
        lambda: compute_shape(dataset, subject_id, structure, params, read).to_arrays(),
        required=SHAPE_ARRAYS)
    shape = Shape.from_arrays(arrays)
    shape.subject_id, shape.structure = subject_id, structure
    shape.anchor = prepare_anchor(dataset, subject_id, cache_dir, read) if anchor is None else anchor()
    return shape


def prepare_subject_shapes(dataset, subject_id: str, structures: tuple[str, ...], params: ShapeParams,
                           cache_dir: str | Path | None = None) -> list[Shape]:
    """The shapes of several structures of one subject, in ``structures`` order; its label map
    is read once, and only if a shape is not cached."""
    read = functools.cache(lambda: dataset.read(subject_id))
    anchor = functools.cache(lambda: prepare_anchor(dataset, subject_id, cache_dir, read))
    return [prepare_shape(dataset, subject_id, s, params, cache_dir, read, anchor) for s in structures]


def prepare_shapes(dataset, subject_ids: list[str], structures: tuple[str, ...], params: ShapeParams,
                   cache_dir: str | Path | None = None, n_jobs: int = 1) -> dict[tuple[str, str], Shape]:
    """All ``(subject, structure)`` shapes, computed in parallel (joblib) with a progress bar.

    One job per subject (:func:`prepare_subject_shapes`): with several structures, each label map
    is read once, not once per structure."""
    from kneefm.parallel import parallel_map

    structures = tuple(structures)
    results = parallel_map(prepare_subject_shapes,
                           ((dataset, sid, structures, params, cache_dir) for sid in subject_ids), n_jobs)
    shapes = {}
    for sid, subject_shapes in zip(subject_ids, progress(results, f"shapes {','.join(structures)}",
                                                         total=len(subject_ids))):
        shapes.update({(sid, s): shape for s, shape in zip(structures, subject_shapes)})
    return shapes


def _subject_shape_files(dataset, subject_id: str, structures: tuple[str, ...], params: ShapeParams,
                         cache_dir: str | Path) -> tuple[list[Path], np.ndarray | None]:
    """A worker's task for :func:`prepare_shape_store`: the subject's shapes made (or found) in the
    cache; returns their files and the subject's anchor, not the shapes."""
    shapes = prepare_subject_shapes(dataset, subject_id, structures, params, cache_dir)
    files = [Path(cache_dir) / "shapes" / f"{_shape_stem(dataset, subject_id, s, params)}.npz" for s in structures]
    return files, shapes[0].anchor if shapes else None


def prepare_shape_store(dataset, subject_ids: list[str], structures: tuple[str, ...], params: ShapeParams,
                        cache_dir: str | Path | None = None, n_jobs: int = 1, keep: int = 32) -> ShapeStore:
    """:func:`prepare_shapes` for a whole cohort: the same shapes behind a
    :class:`~kneefm.geometry.shape_store.ShapeStore` that reads each from its cache file when asked
    for (keeping ``keep`` loaded) instead of holding all of them; without ``cache_dir``, one that
    holds them."""
    if cache_dir is None:
        return ShapeStore(shapes=prepare_shapes(dataset, subject_ids, structures, params, None, n_jobs), keep=keep)
    from kneefm.parallel import parallel_map

    structures = tuple(structures)
    results = parallel_map(_subject_shape_files,
                           ((dataset, sid, structures, params, cache_dir) for sid in subject_ids), n_jobs)
    files, anchors = {}, {}
    for sid, (paths, anchor) in zip(subject_ids, progress(results, f"shapes {','.join(structures)}",
                                                          total=len(subject_ids))):
        files.update({(sid, s): path for s, path in zip(structures, paths)})
        anchors[sid] = anchor
    return ShapeStore(files=files, anchors=anchors, keep=keep)
