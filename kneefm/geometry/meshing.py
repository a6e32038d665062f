"""Binary mask -> closed triangle surface in world millimetres.

Pipeline (the paper's Section 3 "Mesh Generation"):

1. optional light Gaussian smoothing of the 0/1 mask (``smooth_sigma_mm``; reduces the voxel
   staircase that would otherwise dominate curvature-based descriptors),
2. marching cubes at level 0.5 on the zero-padded mask, in voxel indices; for the bones (FB, TB)
   on the smoothed field sampled every ``s_a = max(1, round(bone_grid_mm / spacing_a))`` voxels
   along each axis a (``bone_grid_mm`` 1.2: every 2nd voxel of a 0.6 x 0.6 x 0.7 mm map). A bone
   decimated to 8000 faces has ~2 mm edges, so its ~100K-face full-resolution surface only made
   the decimation slow: on the phantom the 8000-face FB / TB mesh from the sampled field lies
   0.06-0.07 mm on average (at most 0.29 mm) from the full-resolution marching-cubes surface (the
   full-resolution path: 0.02 mm), and it decimates 5-10x faster (FB 0.8-1.4 -> 0.10-0.13 s).
   Cartilage, 1.5-3.5 mm thin, is always marched at full resolution,
3. vertices to world mm through the full 4x4 affine (``nibabel.affines.apply_affine``; any
   rotation, shear or anisotropic spacing), faces flipped when the affine reverses handedness,
4. merge close vertices, keep the largest connected component,
5. quadric edge-collapse decimation (Open3D) to ``target_faces`` (default 8000, ~4K vertices),
6. clean-up and a manifold / watertight check (:func:`mesh_quality`; the self-intersection test
   is Open3D's, in linear time: :mod:`kneefm.geometry.intersections`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from kneefm.errors import KneeFMError
from kneefm.geometry.intersections import self_intersecting
from kneefm.geometry.mesh_ops import signed_volume, vertex_components
from kneefm.structures import BONES

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MeshingParams:
    """Parameters of :func:`mask_to_mesh` (also the cache key of the shape pipeline)."""

    target_faces: int = 8000
    smooth_sigma_mm: float = 0.5
    merge_tol_mm: float = 1e-4
    require_watertight: bool = False
    bone_grid_mm: float | None = 1.2   # FB / TB marched on a field sampled this coarsely (None: every voxel)

    @classmethod
    def from_config(cls, shape) -> "MeshingParams":
        """From a run's ``shape`` settings (a mapping; missing keys take the defaults)."""
        shape = shape if shape is not None else {}
        bone_grid = shape.get("bone_grid_mm")    # absent (runs before the setting): every voxel, as they were
        return cls(target_faces=int(shape.get("target_faces", cls.target_faces)),
                   smooth_sigma_mm=float(shape.get("smooth_sigma_mm", cls.smooth_sigma_mm)),
                   bone_grid_mm=None if bone_grid is None else float(bone_grid))


def largest_component(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep the connected component with the most faces; drop unreferenced vertices."""
    n_comp, labels = vertex_components(len(verts), faces)
    if n_comp > 1:
        face_label = labels[faces[:, 0]]
        keep = np.bincount(face_label).argmax()
        faces = faces[face_label == keep]
    used = np.zeros(len(verts), dtype=bool)
    used[faces] = True
    used = np.flatnonzero(used)  # = np.unique(faces)
    remap = -np.ones(len(verts), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return verts[used], remap[faces]


def _o3d_mesh(verts: np.ndarray, faces: np.ndarray):
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(verts, np.float64)),
                                     o3d.utility.Vector3iVector(np.asarray(faces, np.int32)))
    return mesh


def _cleanup(mesh, merge_tol: float):
    mesh = mesh.merge_close_vertices(merge_tol)
    mesh.remove_duplicated_vertices()
    mesh.remove_duplicated_triangles()
    mesh.remove_degenerate_triangles()
    mesh.remove_non_manifold_edges()
    mesh.remove_unreferenced_vertices()
    return mesh


def mesh_quality(verts: np.ndarray, faces: np.ndarray) -> dict[str, bool | int]:
    """Manifold / watertight flags (Open3D's definitions) and the number of components.

    ``edge_manifold`` (every edge in exactly two triangles) and ``vertex_manifold`` are Open3D's;
    ``self_intersecting`` is Open3D's ``is_self_intersecting`` computed in about linear time
    (:func:`kneefm.geometry.intersections.self_intersecting`); ``watertight`` is Open3D's
    ``is_watertight``, which is defined as ``edge_manifold and vertex_manifold and not
    self_intersecting`` (taken from the flags instead of running the all-pairs test again).
    """
    mesh = _o3d_mesh(verts, faces)
    edge_manifold = bool(mesh.is_edge_manifold(allow_boundary_edges=False))
    vertex_manifold = bool(mesh.is_vertex_manifold())
    intersecting = self_intersecting(verts, faces)
    return {
        "edge_manifold": edge_manifold,
        "vertex_manifold": vertex_manifold,
        "watertight": edge_manifold and vertex_manifold and not intersecting,
        "self_intersecting": intersecting,
        "n_components": int(vertex_components(len(verts), faces)[0]),
    }


def decimate(verts: np.ndarray, faces: np.ndarray, target_faces: int,
             merge_tol: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """Quadric edge-collapse decimation to about ``target_faces`` faces, then clean-up."""
    mesh = _o3d_mesh(verts, faces)
    if len(faces) > target_faces:
        mesh = mesh.simplify_quadric_decimation(target_number_of_triangles=int(target_faces))
    mesh = _cleanup(mesh, merge_tol)
    return np.asarray(mesh.vertices).copy(), np.asarray(mesh.triangles).astype(np.int64)


def crop_to_mask(mask: np.ndarray, margin: int) -> tuple[np.ndarray, np.ndarray]:
    """Crop a mask to its bounding box plus ``margin`` voxels; returns the crop and its offset (3,)."""
    nz = np.nonzero(mask.any(axis=(1, 2)))[0], np.nonzero(mask.any(axis=(0, 2)))[0], np.nonzero(mask.any(axis=(0, 1)))[0]
    lo = np.array([max(a[0] - margin, 0) for a in nz])
    hi = np.array([min(a[-1] + margin + 1, d) for a, d in zip(nz, mask.shape)])
    return mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]], lo.astype(np.float64)


def grid_steps(affine: np.ndarray, grid_mm: float | None) -> np.ndarray:
    """Voxel steps ``s_a = max(1, round(grid_mm / spacing_a))`` per axis (all 1 for None). Shapes: -> (3,) int."""
    if grid_mm is None:
        return np.ones(3, dtype=np.int64)
    if not np.isfinite(grid_mm) or grid_mm <= 0:
        raise KneeFMError(f"the marching grid must be a positive number of mm, got {grid_mm}")
    spacing = np.linalg.norm(np.asarray(affine, dtype=np.float64)[:3, :3], axis=0)
    return np.maximum(1, np.round(grid_mm / spacing)).astype(np.int64)


def marching_cubes_world(mask: np.ndarray, affine: np.ndarray, smooth_sigma_mm: float = 0.0,
                         steps=(1, 1, 1)) -> tuple[np.ndarray, np.ndarray]:
    """Marching cubes of a binary mask; vertices in world mm, faces oriented outward.

    The mask is smoothed at full resolution, then the field is marched on every ``steps[a]``-th
    voxel along axis a (the zero padding is at least one step wide, so the surface stays closed).

    Shapes: mask (X, Y, Z) bool, affine (4, 4), steps (3,) int -> verts (n, 3), faces (f, 3).
    """
    from nibabel.affines import apply_affine
    from scipy.ndimage import gaussian_filter
    from skimage.measure import marching_cubes

    steps = np.asarray(steps, dtype=np.int64)
    pad = max(2, int(steps.max()))
    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    mask, offset = crop_to_mask(mask, margin=2 + int(np.ceil(3 * smooth_sigma_mm / spacing.min())))
    field = np.pad(mask.astype(np.float32), pad)
    level = 0.5
    if smooth_sigma_mm > 0:
        field = gaussian_filter(field, sigma=smooth_sigma_mm / spacing, mode="constant")
        if field.max() <= level:  # a structure thinner than the blur: fall back to the raw mask
            field = np.pad(mask.astype(np.float32), pad)
    if (steps > 1).any():
        field = np.ascontiguousarray(field[::steps[0], ::steps[1], ::steps[2]])
    verts_idx, faces, _, _ = marching_cubes(field, level=level)
    verts = apply_affine(affine, verts_idx * steps - float(pad) + offset)
    faces = faces.astype(np.int64)
    if signed_volume(verts, faces) < 0:
        faces = faces[:, ::-1].copy()
    return verts, faces


def mask_to_mesh(mask: np.ndarray, affine: np.ndarray, params: MeshingParams | None = None, *,
                 path: str | None = None, structure: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Closed surface mesh of a binary mask, in world mm (see the module docstring).

    Raises :class:`KneeFMError` (naming ``path`` and ``structure``) for an empty mask, a mask
    too small to mesh, or an unusable affine. Warns when the result is not watertight (or
    raises if ``params.require_watertight``).

    Shapes: mask (X, Y, Z) -> verts (n, 3) float64 mm, faces (f, 3) int64.
    """
    params = params or MeshingParams()
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 3:
        raise KneeFMError(f"expected a 3-D mask, got shape {mask.shape}", path=path, structure=structure)
    affine = np.asarray(affine, dtype=np.float64)
    if affine.shape != (4, 4) or not np.all(np.isfinite(affine)) or abs(np.linalg.det(affine[:3, :3])) < 1e-12:
        raise KneeFMError("the image affine is missing, singular or not finite", path=path, structure=structure)
    n_vox = int(mask.sum())
    if n_vox == 0:
        raise KneeFMError("the structure's label is absent (empty mask)", path=path, structure=structure)
    if n_vox < 27:
        raise KneeFMError(f"the mask has only {n_vox} voxels: too small to mesh", path=path, structure=structure)
    steps = grid_steps(affine, params.bone_grid_mm if structure in BONES else None)
    verts, faces = marching_cubes_world(mask, affine, params.smooth_sigma_mm, steps)
    verts, faces = largest_component(verts, faces)
    verts, faces = decimate(verts, faces, params.target_faces, params.merge_tol_mm)
    verts, faces = largest_component(verts, faces)
    if len(faces) < 20:
        raise KneeFMError(f"meshing left only {len(faces)} faces", path=path, structure=structure)
    quality = mesh_quality(verts, faces)
    closed = quality["edge_manifold"] and quality["vertex_manifold"]
    if not closed:
        msg = f"mesh is not a closed manifold after decimation ({quality})"
        if params.require_watertight:
            raise KneeFMError(msg, path=path, structure=structure)
        log.warning("%s %s: %s", path or "", structure or "", msg)
    elif quality["self_intersecting"]:
        # thin plates (cartilage) decimated to a few thousand faces may touch themselves; the
        # Laplacian is intrinsic and unaffected, voxelisation by ray parity only locally
        msg = "decimated mesh is closed and manifold but self-intersecting (a thin structure)"
        if params.require_watertight:
            raise KneeFMError(msg, path=path, structure=structure)
        log.info("%s %s: %s", path or "", structure or "", msg)
    return verts, faces
