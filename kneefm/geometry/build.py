"""Assemble a :class:`~kneefm.geometry.shape.Shape` from a triangle mesh."""

from __future__ import annotations

import numpy as np

from kneefm.errors import KneeFMError
from kneefm.geometry.laplacian import cotangent_laplacian, eigenpairs, lumped_mass
from kneefm.geometry.mesh_ops import signed_volume, vertex_components, vertex_normals
from kneefm.geometry.shape import Shape


def make_shape(verts: np.ndarray, faces: np.ndarray, k: int = 35, subject_id: str = "",
               structure: str = "", allow_disconnected: bool = False) -> Shape:
    """Normals, lumped mass and the ``k`` smallest Laplace–Beltrami eigenpairs of a mesh.

    Faces are re-oriented outward when the signed volume is negative. A mesh with several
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
    if signed_volume(verts, faces) < 0:
        faces = faces[:, ::-1].copy()
    stiffness = cotangent_laplacian(verts, faces)
    mass = lumped_mass(verts, faces)
    if np.any(mass <= 0):
        raise KneeFMError(f"{int(np.sum(mass <= 0))} vertices belong to no triangle of positive area",
                          subject=subject_id or None, structure=structure or None)
    evals, evecs = eigenpairs(stiffness, mass, k=k)
    return Shape(verts=verts, faces=faces, normals=vertex_normals(verts, faces), vertex_areas=mass,
                 evals=evals, evecs=evecs, subject_id=subject_id, structure=structure)
