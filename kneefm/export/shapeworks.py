"""Correspondences as ShapeWorks particle files and a ShapeWorks Studio project.

Particle files (ShapeWorks ``Libs/Particles/ParticleFile.cpp``: ``write_particles`` writes one
point per line, ``x y z`` separated by spaces; ``read_particles`` reads whitespace-separated
triples): here one line per template vertex, in template order, so line i of every subject's
file is the same correspondence point.

ShapeWorks names two frames (its optimizer's ``WritePointFiles`` writes ``<name>_local.particles``
from each particle's position on its own shape and ``<name>_world.particles`` from the
Procrustes-transformed position):

- ``<id>_<S>_local.particles``: the subject's own frame, i.e. kneefm's registered points in
  world mm (``registered.npz``);
- ``<id>_<S>_world.particles``: the shared aligned frame, i.e. kneefm's GPA-aligned points (the
  frame the SSM is built in).

Note the clash of names: kneefm's "world mm" is ShapeWorks' "local" frame.

Project (``project.swproj``, ShapeWorks' JSON project: ``JsonProjectReader`` reads a ``data``
list of string -> string maps, one per subject; ``ProjectReader::load_subjects`` takes ``name``
and, per domain ``<S>``, the keys ``shape_<S>`` (original mesh), ``groomed_<S>``,
``local_particles_<S>`` and ``world_particles_<S>``; the domain names come from the ``shape_``
keys). Paths are relative to the project file. Each structure is one domain; the meshes are the
subjects' registered template meshes (PLY, world mm), used as both original and groomed shape.

Shapes: points (n, 3) per file; local / world {S: (N, n_S, 3)}.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from kneefm.cache import atomic_write, atomic_write_text
from kneefm.errors import KneeFMError

PROJECT_NAME = "project.swproj"


def particles_name(subject_id: str, structure: str, frame: str) -> str:
    """``<id>_<S>_<frame>.particles`` with frame ``local`` or ``world`` (module docstring)."""
    if frame not in ("local", "world"):
        raise KneeFMError(f"a ShapeWorks particle frame is 'local' or 'world', got {frame!r}")
    return f"{subject_id}_{structure}_{frame}.particles"


def write_particles(path: str | os.PathLike, points: np.ndarray) -> Path:
    """One ``x y z`` line per point (9 significant digits), atomically."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise KneeFMError(f"particles must be (n, 3), got {p.shape}", path=str(path))
    text = ("%.9g %.9g %.9g\n" * len(p)) % tuple(p.ravel())      # as np.savetxt's fmt, ~10x faster
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def read_particles(path: str | os.PathLike) -> np.ndarray:
    """(n, 3) points of a ``.particles`` file."""
    try:
        p = np.loadtxt(path, ndmin=2)
    except (OSError, ValueError) as exc:
        raise KneeFMError(f"cannot read particles ({exc})", path=str(path)) from exc
    if p.shape[1] != 3:
        raise KneeFMError(f"particles must have 3 columns, got {p.shape[1]}", path=str(path))
    return p


def _relative(path: Path, start: Path) -> str:
    return Path(os.path.relpath(path, start)).as_posix()


def write_shapeworks(directory: str | os.PathLike, subject_ids, local: dict[str, np.ndarray],
                     world: dict[str, np.ndarray], meshes: dict[tuple[str, str], Path] | None = None) -> list[Path]:
    """Both particle files of every subject and structure, and ``project.swproj`` listing them
    (with ``meshes[(id, S)]`` as the shapes when given). Returns the written paths."""
    directory = Path(directory)
    ids = [str(i) for i in subject_ids]
    written, rows = [], []
    for k, sid in enumerate(ids):
        row = {"name": sid}
        for s in local:
            if meshes is not None and (sid, s) in meshes:
                rel = _relative(Path(meshes[(sid, s)]), directory)
                row[f"shape_{s}"] = row[f"groomed_{s}"] = rel
            for frame, points in (("local", local[s]), ("world", world[s])):
                path = write_particles(directory / particles_name(sid, s, frame), points[k])
                written.append(path)
                row[f"{frame}_particles_{s}"] = path.name
        rows.append(row)
    written.append(atomic_write_text(directory / PROJECT_NAME, json.dumps({"data": rows}, indent=4)))
    return written


__all__ = ["write_particles", "read_particles", "write_shapeworks", "particles_name", "PROJECT_NAME"]
