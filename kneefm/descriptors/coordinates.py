"""Raw coordinates as a descriptor: vertex positions centred on the surface centroid."""

from __future__ import annotations

import numpy as np

from kneefm.descriptors.registry import register_descriptor
from kneefm.geometry.shape import Shape


@register_descriptor("xyz")
def xyz(shape: Shape) -> np.ndarray:
    """``v_i - c`` with ``c = sum_i m_i v_i / sum_i m_i`` the area-weighted (lumped-mass) centroid.

    The area weighting makes the centre independent of the mesh resolution; it falls back to
    the plain vertex mean when the vertex areas are unusable.

    Shapes:
        shape with n vertices -> (n, 3) float32, mm.
    """
    verts = np.asarray(shape.verts, dtype=np.float64)
    mass = np.asarray(shape.vertex_areas, dtype=np.float64)
    if mass.shape == (len(verts),) and np.all(mass >= 0) and mass.sum() > 0:
        centre = (mass[:, None] * verts).sum(axis=0) / mass.sum()
    else:
        centre = verts.mean(axis=0)
    return (verts - centre).astype(np.float32)
