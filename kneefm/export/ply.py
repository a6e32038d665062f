"""Triangle meshes as PLY files for ParaView, 3D Slicer and MeshLab (Open3D's writer).

:func:`write_ply` writes binary little-endian PLY with Open3D (``o3d.io.write_triangle_mesh``:
``element vertex`` with ``double x y z``, ``element face`` with ``list uchar uint
vertex_indices``) and adds the header line ``comment SPACE=RAS``: 3D Slicer reads a model's
coordinate system from a ``SPACE=RAS`` / ``SPACE=LPS`` comment and, without one, assumes LPS
(Slicer >= 4.11; ``vtkMRMLModelStorageNode`` reads the PLY comments, and writes the same comment
itself). kneefm's world coordinates are RAS mm (:mod:`kneefm.data.io`), so a subject's mesh
lands on its image in Slicer; ParaView and MeshLab ignore the comment. Written atomically.

Shapes: verts (n, 3) float mm, faces (f, 3) int indices into verts.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import open3d as o3d

from kneefm.cache import atomic_write
from kneefm.errors import KneeFMError

SPACE_COMMENT = b"comment SPACE=RAS\n"


def _mark_space(path: Path) -> None:
    """Insert :data:`SPACE_COMMENT` after the ``format`` line of a PLY header."""
    data = path.read_bytes()
    start = data.find(b"\nformat ")
    end = data.find(b"\n", start + 1)
    if not data.startswith(b"ply\n") or start < 0 or end < 0:
        raise KneeFMError("not a PLY file written by Open3D", path=str(path))
    path.write_bytes(data[:end + 1] + SPACE_COMMENT + data[end + 1:])


def write_ply(path: str | os.PathLike, verts: np.ndarray, faces: np.ndarray,
              colours: np.ndarray | None = None) -> Path:
    """Write one triangle mesh (module docstring) and return its path.

    ``colours`` (n, 3) RGB in [0, 1] per vertex, optional: written as ``uchar red green blue``
    vertex properties (``round(255 c)``), which ParaView, Slicer and MeshLab show as the mesh's colours.
    """
    verts = np.asarray(verts, dtype=np.float64)
    faces = np.asarray(faces)
    if verts.ndim != 2 or verts.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise KneeFMError(f"a mesh needs verts (n, 3) and faces (f, 3), got {verts.shape} and {faces.shape}",
                          path=str(path))
    if faces.size and (faces.min() < 0 or faces.max() >= len(verts)):
        raise KneeFMError(f"faces index vertices outside 0..{len(verts) - 1}", path=str(path))
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts),
                                     o3d.utility.Vector3iVector(faces.astype(np.int32)))
    if colours is not None:
        colours = np.asarray(colours, dtype=np.float64)
        if colours.shape != verts.shape or not np.all(np.isfinite(colours)) or colours.min() < 0 or colours.max() > 1:
            raise KneeFMError(f"colours must be (n={len(verts)}, 3) RGB values in [0, 1], got shape {colours.shape}",
                              path=str(path))
        mesh.vertex_colors = o3d.utility.Vector3dVector(colours)

    def write(tmp: Path) -> None:
        if not o3d.io.write_triangle_mesh(str(tmp), mesh, write_ascii=False):
            raise KneeFMError("Open3D could not write the mesh", path=str(path))
        _mark_space(tmp)

    return atomic_write(path, write)


def _read_mesh(path: str | os.PathLike):
    if not Path(path).exists():
        raise KneeFMError("mesh file not found", path=str(path))
    return o3d.io.read_triangle_mesh(str(path))


def read_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """``(verts (n, 3) float64, faces (f, 3) int64)`` of a PLY mesh (Open3D's reader)."""
    mesh = _read_mesh(path)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.triangles, dtype=np.int64)


def read_ply_colours(path: str | os.PathLike) -> np.ndarray | None:
    """Per-vertex RGB (n, 3) in [0, 1] of a PLY mesh, ``None`` when it has none."""
    mesh = _read_mesh(path)
    return np.asarray(mesh.vertex_colors, dtype=np.float64) if mesh.has_vertex_colors() else None


__all__ = ["write_ply", "read_ply", "read_ply_colours", "SPACE_COMMENT"]
