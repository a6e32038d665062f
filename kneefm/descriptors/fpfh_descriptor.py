"""FPFH: Fast Point Feature Histograms (Rusu, Blodow & Beetz, ICRA 2009) via Open3D, 33 dims.

For each vertex, Open3D's ``compute_fpfh_feature`` bins the Darboux-frame angles
``(alpha, phi, theta)`` of the pairs (vertex, neighbour) into three 11-bin histograms (the
simplified PFH, SPFH), then adds the neighbours' SPFHs weighted by ``1 / distance``; each of
the three histograms is scaled to sum to 100. The neighbours are the points within the
support radius (at most ``max_nn`` nearest of them) and the normals are the shape's outward
vertex normals. The 33-vector is then L2-normalised (``normalize=True``) so that it lives on
the same scale as SHOT.

Vertices with fewer than ``min_neighbors`` other vertices within the radius get a zero
descriptor (one warning with the count); more than half of them is a
:class:`~kneefm.errors.KneeFMError` (radius too small for the mesh).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from kneefm.descriptors.neighbourhoods import check_support, support_radius
from kneefm.descriptors.registry import register_descriptor
from kneefm.geometry.shape import Shape

FPFH_DIM = 33


@register_descriptor("fpfh")
def fpfh(shape: Shape, radius: float | None = None, radius_rel: float | None = None, max_nn: int = 200,
         min_neighbors: int = 5, normalize: bool = True) -> np.ndarray:
    """FPFH-33 at every vertex (Open3D), support radius ``radius`` mm or ``radius_rel * sqrt(area)``.

    Shapes:
        shape with n vertices -> (n, 33) float32 (unit rows when ``normalize``; zero rows for
        vertices with too small a support).
    """
    import open3d as o3d

    verts = np.asarray(shape.verts, dtype=np.float64)
    r = support_radius(shape, radius, radius_rel)
    counts = cKDTree(verts).query_ball_point(verts, r, return_length=True) - 1  # minus the point itself
    sparse = check_support(np.asarray(counts), min_neighbors, r, "FPFH", shape)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(verts))
    pcd.normals = o3d.utility.Vector3dVector(np.asarray(shape.normals, dtype=np.float64))
    feature = o3d.pipelines.registration.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=r, max_nn=int(max_nn)))
    desc = np.asarray(feature.data, dtype=np.float64).T.copy()
    if normalize:
        norm = np.linalg.norm(desc, axis=1, keepdims=True)
        desc = desc / np.where(norm > 0, norm, 1.0)
    desc[sparse] = 0.0
    return desc.astype(np.float32)
