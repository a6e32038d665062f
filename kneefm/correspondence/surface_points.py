"""Points on a subject's surface, not only its vertices: the registered shapes of every matcher.

A point map into vertices (``t2s``) snaps each template vertex to a subject vertex. Where the
template is denser than the subject, or a map is locally many-to-one, several template vertices
land on one subject vertex: the registered mesh gets duplicate points and zero-area faces, and
the vertex spacing (~0.9 mm) becomes a floor under every correspondence error. This module
places every template vertex on a subject *triangle* instead (a triangle id and barycentric
coordinates, :class:`SurfacePoints`):

* rigid ICP: the closest point of the subject's surface to the moved template vertex
  (:func:`closest_points_on_surface`, Open3D's ``RaycastingScene``);
* functional maps: the precise map of Ezuz & Ben-Chen (2017, "Deblurring and denoising of maps
  between shapes"): a point ``p = Σ_c λ_c v_c`` of subject triangle ``(a, b, c)`` carries the
  embedding ``Σ_c λ_c E_dst[v_c]`` (the embeddings are piecewise-linear functions on the mesh), so
  template vertex ``i`` goes to the point of the subject's surface whose embedding is nearest to
  ``E_src[i]``: ``min over triangles t and λ in the simplex of || Σ_c λ_c E_dst[t_c] − E_src[i] ||``
  (:func:`precise_pointmap`). The search runs over the triangles around the nearest vertex of
  the vertex-to-vertex map, which contains its optimum whenever the nearest vertex does; the
  result is never farther in the embedding than that vertex (a corner of every such triangle).

Both can fold: several template vertices land on one subject vertex, edge or crease (a thin
shell's rim), and their faces lose their area. :func:`relax_collapsed_faces` spreads the corners of
such faces along the surface by a few umbrella steps; every matcher applies it to its surface
points.

Shapes: ``triangles`` (n,) int64 face ids, ``barycentric`` (n, 3) float64, rows summing to 1,
weights of the triangle's three corners in the order of ``faces[triangles]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kneefm.geometry.shape import Shape
from kneefm.errors import KneeFMError


@dataclass(frozen=True)
class SurfacePoints:
    """Points on a triangle mesh: per point a face id and barycentric weights of its corners.

    Shapes:
        triangles: (n,) int64; barycentric: (n, 3) float64, non-negative, rows summing to 1.
    """

    triangles: np.ndarray
    barycentric: np.ndarray

    def positions(self, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """World positions ``Σ_c λ_c verts[faces[t, c]]``: (n, 3)."""
        corners = np.asarray(verts)[np.asarray(faces)[self.triangles]]          # (n, 3 corners, 3)
        return np.einsum("nc,ncd->nd", self.barycentric, corners)

    def nearest_corner(self, faces: np.ndarray) -> np.ndarray:
        """The corner vertex of largest weight of each point: (n,) int64 (a vertex point map)."""
        return np.asarray(faces)[self.triangles, np.argmax(self.barycentric, axis=1)].astype(np.int64)


def closest_points_on_surface(verts: np.ndarray, faces: np.ndarray, queries: np.ndarray) -> SurfacePoints:
    """The closest point of the mesh ``(verts, faces)`` to every query point (exact, Open3D).

    Open3D returns per query the face id and ``(u, v)`` with ``p = (1 − u − v) a + u b + v c``
    for the face's corners ``(a, b, c)``; it works in float32 (about 1e-5 mm at knee scales).

    Shapes:
        verts: (n_v, 3), faces: (n_f, 3), queries: (n, 3) -> :class:`SurfacePoints` of n points.
    """
    import open3d as o3d

    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(np.asarray(verts, dtype=np.float32))
    mesh.triangle.indices = o3d.core.Tensor(np.asarray(faces, dtype=np.int32))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    found = scene.compute_closest_points(o3d.core.Tensor(np.asarray(queries, dtype=np.float32)))
    triangles = found["primitive_ids"].numpy().astype(np.int64)
    uv = found["primitive_uvs"].numpy().astype(np.float64)
    bary = np.clip(np.c_[1.0 - uv.sum(axis=1), uv], 0.0, 1.0)
    return SurfacePoints(triangles, bary / bary.sum(axis=1, keepdims=True))


def relax_collapsed_faces(surface: SurfacePoints, template: Shape, verts: np.ndarray, faces: np.ndarray,
                          collapse_ratio: float = 0.01, n_iter: int = 3) -> SurfacePoints:
    """Spread the registered points of template faces that collapsed onto the subject's surface.

    A closest-point or embedding projection sends several template vertices to one subject
    vertex, edge or crease (a thin shell's rim, a ridge): their faces lose their area (zero-area,
    duplicated points). A registered face is *collapsed* when its area is below
    ``collapse_ratio`` times the face's area on the template. Each of its corners ``v`` takes one
    umbrella step on the surface, ``p_v <- closest surface point to mean_{u ~ v} p_u`` (the mean
    over its template neighbours), ``n_iter`` times (collapsed faces re-detected each time); every
    other point is left where it was. Uses only the template's connectivity and the registered
    points, so it moves with any rigid motion of the subject.

    Shapes: surface of the template's n_T vertices on the subject mesh ``(verts, faces)``.
    """
    from kneefm.geometry.mesh_ops import face_normals_and_areas, vertex_adjacency

    _, template_area = face_normals_and_areas(template.verts, template.faces)
    adjacency = vertex_adjacency(template.n_verts, template.faces)
    degree = np.maximum(np.asarray(adjacency.sum(axis=1)).ravel(), 1.0)
    triangles, barycentric = surface.triangles.copy(), surface.barycentric.copy()
    points = SurfacePoints(triangles, barycentric).positions(verts, faces)
    for _ in range(int(n_iter)):
        _, area = face_normals_and_areas(points, template.faces)
        collapsed = area < collapse_ratio * template_area
        if not collapsed.any():
            break
        moving = np.unique(template.faces[collapsed])
        target = (adjacency[moving] @ points) / degree[moving, None]
        moved = closest_points_on_surface(verts, faces, target)
        triangles[moving], barycentric[moving] = moved.triangles, moved.barycentric
        points[moving] = moved.positions(verts, faces)
    return SurfacePoints(triangles, barycentric)


def project_onto_triangles(q: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Closest point of each triangle ``(a, b, c)`` to ``q``, in any dimension ``d``.

    Minimises ``|| a + u (b − a) + v (c − a) − q ||²`` over ``u, v >= 0, u + v <= 1``: the
    unconstrained 2×2 normal equations where their solution lies inside the triangle, else the
    best of the three edges (each a clamped 1-D projection). Degenerate triangles fall to the edges.

    Shapes:
        q, a, b, c: (m, d) -> barycentric (m, 3) weights of (a, b, c), squared distance (m,).
    """
    e0, e1, r = b - a, c - a, q - a
    A, B, C = (np.einsum("ij,ij->i", x, y) for x, y in ((e0, e0), (e0, e1), (e1, e1)))
    D, E, F = np.einsum("ij,ij->i", e0, r), np.einsum("ij,ij->i", e1, r), np.einsum("ij,ij->i", r, r)

    def sq_dist(u, v):
        return u * u * A + 2 * u * v * B + v * v * C - 2 * u * D - 2 * v * E + F

    def clamp(x):
        return np.clip(x, 0.0, 1.0)

    with np.errstate(divide="ignore", invalid="ignore"):
        det = A * C - B * B
        u_in, v_in = (C * D - B * E) / det, (A * E - B * D) / det
        inside = (det > 1e-12 * (A * C + 1e-300)) & (u_in >= 0) & (v_in >= 0) & (u_in + v_in <= 1)
        t_ab = clamp(np.where(A > 0, D / A, 0.0))                    # on a-b: u = t, v = 0
        t_ac = clamp(np.where(C > 0, E / C, 0.0))                    # on a-c: u = 0, v = t
        bc = A - 2 * B + C                                           # |c − b|²
        t_bc = clamp(np.where(bc > 0, (A - B + E - D) / bc, 0.0))    # on b-c: u = 1 − t, v = t
    candidates = [(np.where(inside, u_in, 0.0), np.where(inside, v_in, 0.0)), (t_ab, 0.0 * t_ab),
                  (0.0 * t_ac, t_ac), (1.0 - t_bc, t_bc)]
    dists = np.stack([np.where(inside, sq_dist(*candidates[0]), np.inf)]
                     + [sq_dist(u, v) for u, v in candidates[1:]])
    best = np.argmin(dists, axis=0)
    u = np.choose(best, [cu for cu, _ in candidates])
    v = np.choose(best, [cv for _, cv in candidates])
    return np.c_[1.0 - u - v, u, v], np.maximum(np.choose(best, dists), 0.0)


def vertex_faces(faces: np.ndarray, n_verts: int) -> tuple[np.ndarray, np.ndarray]:
    """Faces around each vertex as CSR: ``face_ids[start[v]:start[v + 1]]`` (all faces holding ``v``).

    Shapes:
        faces: (n_f, 3) -> start (n_verts + 1,), face_ids (3 n_f,).
    """
    flat = np.asarray(faces, dtype=np.int64).ravel()
    order = np.argsort(flat, kind="stable")
    start = np.r_[0, np.cumsum(np.bincount(flat, minlength=n_verts))]
    return start, order // 3


def precise_pointmap(emb_src: np.ndarray, emb_dst: np.ndarray, faces_dst: np.ndarray,
                     t2s: np.ndarray) -> SurfacePoints:
    """Ezuz & Ben-Chen's precise map: each source embedding projected onto the destination triangles
    around its nearest destination vertex ``t2s[i]`` (module docstring).

    Shapes:
        emb_src: (n_src, p), emb_dst: (n_dst, p), faces_dst: (n_f, 3), t2s: (n_src,) -> SurfacePoints
        of n_src points on the destination.
    """
    emb_src, emb_dst = np.asarray(emb_src, np.float64), np.asarray(emb_dst, np.float64)
    faces_dst = np.asarray(faces_dst, dtype=np.int64)
    t2s = np.asarray(t2s, dtype=np.int64)
    start, face_ids = vertex_faces(faces_dst, len(emb_dst))
    counts = start[t2s + 1] - start[t2s]
    if np.any(counts == 0):
        raise KneeFMError(f"{int(np.sum(counts == 0))} matched destination vertices lie on no triangle")
    query = np.repeat(np.arange(len(t2s)), counts)                       # one row per (query, face) pair
    offsets = np.arange(len(query)) - np.repeat(np.cumsum(counts) - counts, counts)
    cand = face_ids[np.repeat(start[t2s], counts) + offsets]
    corners = faces_dst[cand]
    bary, dist = project_onto_triangles(emb_src[query], *(emb_dst[corners[:, j]] for j in range(3)))
    order = np.lexsort((dist, query))                                    # by query, then distance
    first = order[np.r_[0, np.flatnonzero(np.diff(query[order])) + 1]]  # the nearest pair of each query
    return SurfacePoints(cand[first], bary[first])


def registration_quality(points: np.ndarray, faces: np.ndarray, area_tol_mm2: float = 1e-6,
                         dup_tol_mm: float = 1e-6, self_intersections: bool = True) -> dict[str, float]:
    """Defects of a registered mesh (the template's faces on the registered points).

    ``duplicate_rate``: fraction of points within ``dup_tol_mm`` of an earlier point;
    ``zero_area_face_rate``: fraction of faces of area below ``area_tol_mm2``;
    ``self_intersection_rate`` (with ``self_intersections``; ~0.2 s for 8K faces): fraction of
    faces intersecting another face (Open3D).

    Shapes:
        points: (n, 3), faces: (f, 3) -> dict of three floats in [0, 1].
    """
    import open3d as o3d
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    pairs = cKDTree(points).query_pairs(dup_tol_mm, output_type="ndarray")
    duplicates = len(np.unique(pairs.max(axis=1))) if len(pairs) else 0
    p0, p1, p2 = (points[faces[:, j]] for j in range(3))
    areas = 0.5 * np.linalg.norm(np.cross(p1 - p0, p2 - p0), axis=1)
    out = {"duplicate_rate": duplicates / len(points), "zero_area_face_rate": float(np.mean(areas < area_tol_mm2))}
    if self_intersections:
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(points), o3d.utility.Vector3iVector(faces))
        crossing = np.asarray(mesh.get_self_intersecting_triangles())
        out["self_intersection_rate"] = len(np.unique(crossing)) / len(faces) if len(crossing) else 0.0
    return out
