"""Assemble a :class:`~kneefm.geometry.shape.Shape` from a triangle mesh (meshed from a mask, or given).

A surface given as a mesh (:class:`kneefm.data.meshes.MeshFolder`) skips meshing; before its
Shape is built, :func:`surface_to_shape_mesh` gives it what meshing gives a mask's surface:
merged duplicate vertices, no degenerate or duplicated triangles, the largest connected
component (a warning names what was dropped) and quadric decimation to ``target_faces``
(denser meshes only), so shapes from meshes and from label maps have the same resolution.
"""

from __future__ import annotations

import logging

import numpy as np

from kneefm.errors import KneeFMError
from kneefm.geometry.laplacian import cotangent_laplacian, eigenpairs, lumped_mass
from kneefm.geometry.mesh_ops import signed_volume, vertex_components, vertex_normals
from kneefm.geometry.meshing import MeshingParams, decimate, largest_component
from kneefm.geometry.shape import Shape

log = logging.getLogger(__name__)


def surface_to_shape_mesh(verts: np.ndarray, faces: np.ndarray, params: MeshingParams | None = None, *,
                          path: str | None = None, structure: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A given surface cleaned, reduced to its largest component and decimated (module docstring).

    Shapes: verts (n, 3) mm, faces (f, 3) -> the same, at most about ``params.target_faces`` faces.
    """
    params = params or MeshingParams()
    verts, faces = decimate(np.asarray(verts, np.float64), np.asarray(faces, np.int64), params.target_faces,
                            params.merge_tol_mm)
    if len(faces) == 0:
        raise KneeFMError("the mesh has no triangles left after removing degenerate ones", path=path,
                          structure=structure)
    n_comp, _ = vertex_components(len(verts), faces)
    kept_verts, kept_faces = largest_component(verts, faces)
    if n_comp > 1:
        log.warning("%s%s: the mesh has %d connected components; kept the largest (%d of %d faces)", path or "mesh",
                    f", structure {structure}" if structure else "", n_comp, len(kept_faces), len(faces))
    return kept_verts, kept_faces


def make_shape(verts: np.ndarray, faces: np.ndarray, k: int = 35, subject_id: str = "",
               structure: str = "", allow_disconnected: bool = False, reorient: bool = True) -> Shape:
    """Normals, lumped mass and the ``k`` smallest Laplace–Beltrami eigenpairs of a mesh.

    Faces are re-oriented outward when the signed volume is negative (``reorient``; an open
    surface, such as a bone cut to a field of view, keeps the orientation it has: its signed
    volume depends on the origin). A mesh with several
    connected components has one zero eigenvalue per component, and a functional map
    between such spectra is ill defined: it is refused unless ``allow_disconnected``.

    Shapes:
        verts (n, 3) mm, faces (f, 3) -> Shape with evals (k,), evecs (n, k).
    """
    verts = np.asarray(verts, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if verts.ndim != 2 or verts.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise KneeFMError(f"expected verts (n,3) and faces (f,3), got {verts.shape} and {faces.shape}",
                          subject=subject_id or None, structure=structure or None)
    if len(faces) == 0 or faces.min() < 0 or faces.max() >= len(verts):
        raise KneeFMError("mesh has no faces or face indices out of range",
                          subject=subject_id or None, structure=structure or None)
    if not np.all(np.isfinite(verts)):
        raise KneeFMError("mesh vertices contain NaN or inf", subject=subject_id or None,
                          structure=structure or None)
    n_comp, _ = vertex_components(len(verts), faces)
    if n_comp > 1 and not allow_disconnected:
        raise KneeFMError(
            f"mesh has {n_comp} connected components, so its Laplace–Beltrami spectrum has {n_comp} zero "
            "eigenvalues and functional maps are ill defined; keep the largest component "
            "(kneefm.geometry.meshing.largest_component)", subject=subject_id or None,
            structure=structure or None)
    if reorient and signed_volume(verts, faces) < 0:
        faces = faces[:, ::-1].copy()
    stiffness = cotangent_laplacian(verts, faces)
    mass = lumped_mass(verts, faces)
    if np.any(mass <= 0):
        raise KneeFMError(f"{int(np.sum(mass <= 0))} vertices belong to no triangle of positive area",
                          subject=subject_id or None, structure=structure or None)
    evals, evecs = eigenpairs(stiffness, mass, k=k)
    return Shape(verts=verts, faces=faces, normals=vertex_normals(verts, faces), vertex_areas=mass,
                 evals=evals, evecs=evecs, subject_id=subject_id, structure=structure)
