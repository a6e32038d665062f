"""A run's shapes, read from their cache files when asked for instead of all held in memory.

A :class:`~kneefm.geometry.shape.Shape` of 4000 vertices with 35 eigenpairs is about 1.5 MB
(the eigenvectors are 1.1 MB of it), so 507 knees x 5 structures would hold 3.9 GB. The shapes
are cached on disk anyway (:mod:`kneefm.geometry.pipeline`); the store keeps only each one's file
and its subject's knee anchor points (1500 x 3, 36 KB per subject) and reads a shape back when it
is asked for (a few ms), keeping the ``keep`` most recently used ones, so that the template's
shapes, which every subject's matching reads, stay loaded. Without a cache folder there is
nothing to read back: the store holds the shapes themselves.

A shape read back is equal, array for array, to the one the pipeline returned (the pipeline
itself returns the cached arrays). Its file must stay in place while the run lasts; a missing or
unreadable one is an error that names it.
"""

from __future__ import annotations

import collections
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np

from kneefm.cache import load_npz
from kneefm.errors import KneeFMError
from kneefm.geometry.shape import Shape

Key = tuple[str, str]          # (subject id, structure)
#: the arrays a cached shape file must have (:meth:`Shape.to_arrays`)
SHAPE_ARRAYS = ("verts", "faces", "evecs", "evals", "vertex_areas", "normals")


def read_shape_file(path: Path, subject_id: str, structure: str, anchor: np.ndarray | None = None) -> Shape:
    """The shape cached in ``path`` (:meth:`Shape.to_arrays`), with its ids and anchor; a missing or
    unreadable file is an error that names it."""
    arrays = load_npz(path, SHAPE_ARRAYS)
    if arrays is None:
        raise KneeFMError("the cached shape file is missing or unreadable (was the cache folder cleared during "
                          "the run?): run again to rebuild it", path=str(path), subject=subject_id,
                          structure=structure)
    shape = Shape.from_arrays(arrays)
    shape.subject_id, shape.structure = subject_id, structure
    shape.anchor = anchor
    return shape


class ShapeStore(Mapping):
    """``(subject, structure) -> Shape``: from ``files`` (cache files, read on demand) or ``shapes``
    (held). ``anchors``: subject id -> ``(a, 3)`` anchor points or None, attached to each shape
    read. ``keep``: shapes kept loaded (least recently used ones are dropped)."""

    def __init__(self, files: Mapping[Key, Path] | None = None, anchors: Mapping[str, np.ndarray | None] | None = None,
                 shapes: Mapping[Key, Shape] | None = None, keep: int = 32):
        if (files is None) == (shapes is None):
            raise ValueError("a ShapeStore is built from cache files or from shapes, one of the two")
        self.files = None if files is None else {k: Path(p) for k, p in files.items()}
        self.anchors = dict(anchors or {})
        self.held = None if shapes is None else dict(shapes)
        self.keep = int(keep)
        self._loaded: collections.OrderedDict[Key, Shape] = collections.OrderedDict()

    def __getitem__(self, key: Key) -> Shape:
        if self.held is not None:
            return self.held[key]
        if key in self._loaded:
            self._loaded.move_to_end(key)
            return self._loaded[key]
        shape = self._read(key, self.files[key])
        self._loaded[key] = shape
        while len(self._loaded) > self.keep:
            self._loaded.popitem(last=False)
        return shape

    def _read(self, key: Key, path: Path) -> Shape:
        return read_shape_file(path, *key, self.anchors.get(key[0]))

    @property
    def _entries(self) -> dict:
        """The keys' dict: the files, or the held shapes."""
        return self.files if self.files is not None else self.held

    def __iter__(self) -> Iterator[Key]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: object) -> bool:
        return key in self._entries
