"""Every shape's descriptor of a run, kept on disk instead of in memory.

A run's descriptors grow with the cohort: SHOT is 352 float32 per vertex, 5.6 MB for a
4000-vertex shape, so 507 knees x 5 structures would hold 14 GB. With a cache folder the store
only computes them (in parallel, each worker writing its own cache file) and keeps nothing: a
descriptor is read back from its cache file when it is asked for (a few ms), and a worker's task
is sent a :class:`DescriptorRef` (a name, parameters and a folder) instead of the array, so
neither the run nor its task queue holds them. Without a cache folder there is nowhere to read
them back from: the store keeps the arrays in memory, as before.

Use: ``store = DescriptorStore.compute(shapes, "shot", params, cache_dir, n_jobs)``; then
``store[(subject, structure)]`` is the ``(n, d)`` float32 array and ``store.source(key)`` what a
task gets (turned back into the array by :func:`resolve_descriptor` next to the shape).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from kneefm.descriptors.registry import compute_descriptor
from kneefm.geometry.shape import Shape

Key = tuple[str, str]          # (subject id, structure)


@dataclass(frozen=True)
class DescriptorRef:
    """Where a shape's descriptor is cached: small and picklable, sent to workers instead of the
    array. ``load(shape)`` reads it (:func:`~kneefm.descriptors.compute_descriptor`, which finds
    the file by the shape's content and computes and writes it again if it has gone)."""

    name: str
    cache_dir: Path
    params: dict[str, Any] = field(default_factory=dict)

    def load(self, shape: Shape) -> np.ndarray:
        """``(n, d)`` float32, ``n = shape.n_verts``."""
        return compute_descriptor(self.name, shape, cache_dir=self.cache_dir, **self.params)


def resolve_descriptor(descriptor: np.ndarray | DescriptorRef | None, shape: Shape) -> np.ndarray | None:
    """The array behind what a task was given: an array or None as is, a reference loaded for ``shape``."""
    return descriptor.load(shape) if isinstance(descriptor, DescriptorRef) else descriptor


def _compute_and_drop(ref: DescriptorRef, shape: Shape) -> tuple[int, int]:
    """A worker's task: compute (or find) the cached descriptor and return only its size, so that
    the arrays do not travel back to the run."""
    return tuple(ref.load(shape).shape)


class DescriptorStore(Mapping):
    """``(subject, structure) -> (n, d) float32`` descriptor of ``shapes[key]``.

    With ``cache_dir`` nothing is held: each look-up reads the cache file; without, the arrays
    are held in ``memory``. Iteration and ``len`` follow ``shapes``.
    """

    def __init__(self, shapes: Mapping[Key, Shape], name: str, params: dict[str, Any] | None = None,
                 cache_dir: str | Path | None = None, memory: dict[Key, np.ndarray] | None = None):
        self.shapes = shapes
        self.name = name
        self.ref = None if cache_dir is None else DescriptorRef(name, Path(cache_dir), dict(params or {}))
        if self.ref is None and memory is None:
            raise ValueError("a DescriptorStore without a cache folder needs its arrays (memory=...)")
        self.memory = {} if self.ref is not None else dict(memory)

    @classmethod
    def compute(cls, shapes: Mapping[Key, Shape], name: str, params: dict[str, Any] | None = None,
                cache_dir: str | Path | None = None, n_jobs: int = 1) -> "DescriptorStore":
        """Compute every shape's descriptor in parallel (:func:`kneefm.parallel.parallel_map`)
        with a progress line; with ``cache_dir`` each is written to the cache by its worker and
        dropped, else all are returned and held."""
        from kneefm.parallel import parallel_map
        from kneefm.progress import progress

        params = dict(params or {})
        keys = list(shapes)
        label = f"descriptors {name}"
        if cache_dir is None:
            describe = partial(compute_descriptor, **params)
            results = parallel_map(describe, ((name, shapes[k]) for k in keys), n_jobs)
            return cls(shapes, name, params, memory=dict(zip(keys, progress(results, label, total=len(keys)))))
        ref = DescriptorRef(name, Path(cache_dir), params)
        for _ in progress(parallel_map(_compute_and_drop, ((ref, shapes[k]) for k in keys), n_jobs), label,
                          total=len(keys)):
            pass
        return cls(shapes, name, params, cache_dir)

    def __getitem__(self, key: Key) -> np.ndarray:
        if self.ref is None:
            return self.memory[key]
        return self.ref.load(self.shapes[key])

    def source(self, key: Key) -> np.ndarray | DescriptorRef:
        """What a worker's task is given for ``key``: the reference (cached store) or the array."""
        if key not in self.shapes:
            raise KeyError(key)
        return self.ref if self.ref is not None else self.memory[key]

    def __iter__(self) -> Iterator[Key]:
        return iter(self.shapes)

    def __len__(self) -> int:
        return len(self.shapes)

    def __contains__(self, key: object) -> bool:
        return key in self.shapes
