"""An image's field of view as half-spaces, surfaces cut to a region, boundary loops capped."""

import numpy as np
import pytest

from kneefm.geometry.field_of_view import Halfspaces, cut_surface, field_of_view
from kneefm.geometry.mesh_ops import boundary_loops, close_boundary_loops, mesh_edges, signed_volume
from tests.helpers.meshes import icosphere, random_rotation


def _oblique_affine() -> np.ndarray:
    A = np.eye(4)
    A[:3, :3] = random_rotation(np.random.default_rng(3)) @ np.diag([0.6, 0.7, 1.1])
    A[:3, 3] = [-30.0, 12.0, 55.0]
    return A


def _world(affine, index):
    return np.asarray(index, float) @ affine[:3, :3].T + affine[:3, 3]


def test_the_box_is_the_voxel_cells_and_the_margin_shrinks_it_by_mm():
    shape = (20, 30, 12)
    for affine in (np.diag([0.6, 0.6, 0.7, 1.0]), _oblique_affine()):
        box = field_of_view(affine, shape)
        corners = np.array([[-0.5, -0.5, -0.5], [19.5, 29.5, 11.5]])
        inside = _world(affine, corners + [[1e-6] * 3, [-1e-6] * 3])
        outside = _world(affine, corners + [[-1e-3] * 3, [1e-3] * 3])
        assert box.contains(inside).all() and not box.contains(outside).any()
        # depth of a voxel centre: brute force, its distance (mm) to each face plane along the face's normal
        rng = np.random.default_rng(0)
        idx = rng.uniform([-0.5] * 3, np.array(shape) - 0.5, size=(200, 3))
        # mm per index step, normal to a face
        spacing_normal = 1.0 / np.linalg.norm(np.linalg.inv(affine[:3, :3]), axis=1)
        brute = np.minimum(idx + 0.5, np.array(shape) - 0.5 - idx) * spacing_normal
        np.testing.assert_allclose(box.depth(_world(affine, idx)), brute.min(axis=1), atol=1e-9)
        np.testing.assert_allclose(field_of_view(affine, shape, 2.5).depth(_world(affine, idx)),
                                   brute.min(axis=1) - 2.5, atol=1e-9)


def test_a_region_in_another_frame_holds_the_same_points():
    rng = np.random.default_rng(1)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = random_rotation(rng), [5.0, -3.0, 8.0]
    region_b = field_of_view(_oblique_affine(), (20, 30, 12), 1.0)
    x = rng.uniform(-40, 60, size=(2000, 3))
    y = x @ T[:3, :3].T + T[:3, 3]
    assert 0 < region_b.contains(y).sum() < len(y)
    np.testing.assert_array_equal(region_b.in_source_frame(T).contains(x), region_b.contains(y))
    back = region_b.in_source_frame(T).in_target_frame(T)
    np.testing.assert_allclose(back.depth(y), region_b.depth(y), atol=1e-9)
    both = region_b & Halfspaces([[0.0, 0.0, 1.0]], [0.0])
    np.testing.assert_array_equal(both.contains(y), region_b.contains(y) & (y[:, 2] <= 0))


def test_a_sphere_cut_by_a_plane_keeps_its_cap_oriented_and_indexed():
    verts, faces = icosphere(4, 10.0)
    region = Halfspaces([[0.0, 0.0, 1.0]], [3.0])                   # z <= 3
    v, f, kept = cut_surface(verts, faces, region)
    np.testing.assert_array_equal(v, verts[kept])
    assert np.all(v[:, 2] <= 3.0) and len(v) == np.sum(verts[:, 2] <= 3.0)   # one component: all of them
    normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    centres = v[f].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", normals, centres) > 0)      # still outward, as the sphere's were
    loops = boundary_loops(f)
    assert len(loops) == 1 and np.allclose(np.linalg.norm(v[loops[0], :2], axis=1), np.sqrt(100 - v[loops[0], 2] ** 2))
    with pytest.raises(Exception, match="no triangle"):
        cut_surface(verts, faces, Halfspaces([[0.0, 0.0, 1.0]], [-20.0]))


def test_capped_boundary_loops_close_the_surface_with_the_right_volume():
    """A sphere cut to a slab, capped, is closed and oriented: its volume and that of the two cut-off
    caps, capped alike (the same loops the other way round), add up to the whole sphere's."""
    verts, faces = icosphere(4, 10.0)
    slab = Halfspaces([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]], [4.0, 5.0])     # -5 <= z <= 4
    kept = slab.contains(verts)[faces].all(axis=1)
    v, f, _ = cut_surface(verts, faces, slab)
    assert len(boundary_loops(f)) == 2 and len(f) == kept.sum()
    closed_v, closed_f, n_loops = close_boundary_loops(v, f)
    assert n_loops == 2 and len(closed_v) == len(v) + 2
    assert boundary_loops(closed_f) == []
    e = np.sort(np.concatenate([closed_f[:, [0, 1]], closed_f[:, [1, 2]], closed_f[:, [2, 0]]]), axis=1)
    assert len(e) == 2 * len(mesh_edges(closed_f))                   # every edge in exactly two faces
    rest_v, rest_f, rest_loops = close_boundary_loops(verts, faces[~kept])
    assert rest_loops == 2
    whole = signed_volume(verts, faces)
    assert signed_volume(closed_v, closed_f) + signed_volume(rest_v, rest_f) == pytest.approx(whole, rel=1e-12)
    assert 0.5 * whole < signed_volume(closed_v, closed_f) < 0.9 * whole       # the slab: ~71 % of the ball
    same_v, same_f, none = close_boundary_loops(verts, faces)
    assert none == 0 and len(same_f) == len(faces) and len(same_v) == len(verts)


def test_a_cut_surface_voxelises_as_the_cut_ball():
    """A ball cut by an oblique plane (rays along every grid axis pass through the hole) voxelises,
    capped, as the ball's part on the kept side of the plane."""
    from kneefm.evaluation.voxelize import voxelize_mesh

    verts, faces = icosphere(5, 10.0)
    normal = np.array([1.0, 1.0, 1.0]) / np.sqrt(3.0)
    v, f, _ = cut_surface(verts + 16.0, faces, Halfspaces([normal], [16.0 * np.sqrt(3.0) + 3.0]))
    mask = voxelize_mesh(v, f, (32, 32, 32))
    x, y, z = np.meshgrid(*[np.arange(32)] * 3, indexing="ij")
    p = np.stack([x, y, z], axis=-1) - 16.0
    r, height = np.linalg.norm(p, axis=-1), p @ normal
    cut_height = (v[boundary_loops(f)[0]] - 16.0) @ normal                 # the cut's ring
    sure_in = (r < 9.5) & (height < cut_height.min() - 0.5)
    sure_out = (r > 10.2) | (height > cut_height.max() + 0.5)
    assert sure_in.sum() > 2000
    assert mask[sure_in].all() and not mask[sure_out].any()
