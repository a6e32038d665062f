"""Mesh -> mask / label map: brute-force winding numbers, round trips, oblique grids, overlaps."""

from __future__ import annotations

import warnings

import numpy as np
import open3d as o3d
import pytest

from tests.helpers.grids import mc_mesh, oblique_affine, world_grid
from kneefm.errors import KneeFMError
from kneefm.evaluation.overlap import dice
from kneefm.evaluation.voxelize import combine_masks, voxelize_mesh, voxelize_structures


def winding_number(points: np.ndarray, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Generalised winding number (Van Oosterom–Strackee solid angles / 4 pi) of each point."""
    w = np.zeros(len(points))
    for start in range(0, len(points), 512):
        p = points[start:start + 512, None, :]
        a, b, c = (verts[faces[:, i]][None] - p for i in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        num = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc
               + np.einsum("pfi,pfi->pf", b, c) * la + np.einsum("pfi,pfi->pf", c, a) * lb)
        w[start:start + 512] = (2 * np.arctan2(num, den)).sum(axis=1) / (4 * np.pi)
    return np.abs(w)


def torus_mesh(centre):
    m = o3d.geometry.TriangleMesh.create_torus(torus_radius=6.0, tube_radius=2.5,
                                               radial_resolution=24, tubular_resolution=12)
    return np.asarray(m.vertices) + centre, np.asarray(m.triangles).astype(np.int64)


def grid_centre(shape, affine):
    return (affine @ np.append((np.array(shape) - 1) / 2.0, 1.0))[:3]


@pytest.mark.parametrize("method", ["scanline", "points"])
def test_matches_brute_force_winding_number_on_oblique_grid(method):
    shape = (34, 28, 22)
    aff = oblique_affine()
    verts, faces = torus_mesh(grid_centre(shape, aff))
    got = voxelize_mesh(verts, faces, shape, aff, method=method)
    w = winding_number(world_grid(shape, aff).reshape(-1, 3), verts, faces).reshape(shape)
    assert np.all(np.abs(w - np.round(w)) < 1e-6)  # no voxel centre on the surface
    ref = w > 0.5
    assert ref.sum() > 1000 and (~ref).sum() > 1000
    assert np.array_equal(got, ref)


def test_face_orientation_and_method_do_not_matter():
    """Grid-aligned vertices make rays hit edges and vertices exactly: the votes must cope."""
    shape = (30, 30, 30)
    verts, faces = torus_mesh(np.array([15.0, 15.0, 15.0]))
    a = voxelize_mesh(verts, faces, shape, spacing=(1, 1, 1))
    assert np.array_equal(a, voxelize_mesh(verts, faces[:, ::-1], shape, spacing=(1, 1, 1)))
    assert np.array_equal(a, voxelize_mesh(verts, faces, shape, spacing=(1, 1, 1),
                                           method="points", nsamples=1))
    box = np.zeros(shape, bool)
    box[5:20, 8:17, 3:25] = True
    v, f = mc_mesh(box, np.eye(4))          # vertices on half-integer grid planes
    assert np.array_equal(voxelize_mesh(v, f, shape, spacing=(1, 1, 1)), box)


def test_mesh_partly_outside_grid_equals_crop_of_larger_grid():
    verts, faces = torus_mesh(np.array([10.0, 12.0, 11.0]))
    aff = oblique_affine(offset=(0.0, 0.0, 0.0), angle=0.3)
    full = voxelize_mesh(verts, faces, (50, 50, 50), aff)
    shifted = aff.copy()
    shifted[:3, 3] = aff[:3, :3] @ np.array([7, 3, 9]) + aff[:3, 3]
    for method in ("scanline", "points"):
        part = voxelize_mesh(verts, faces, (12, 40, 10), shifted, method=method)
        assert part.any()
        assert np.array_equal(part, full[7:19, 3:43, 9:19])
    far = voxelize_mesh(verts + 1000.0, faces, (12, 12, 12), spacing=(1, 1, 1))
    assert not far.any()


def test_analytic_sphere_on_oblique_grid():
    shape = (60, 44, 36)
    aff = oblique_affine()
    c = grid_centre(shape, aff)
    m = o3d.geometry.TriangleMesh.create_sphere(radius=9.0, resolution=60)
    got = voxelize_mesh(np.asarray(m.vertices) + c, np.asarray(m.triangles), shape, aff)
    ref = np.linalg.norm(world_grid(shape, aff) - c, axis=-1) < 9.0
    assert dice(got, ref) > 0.99


def ellipsoid_mask(shape, affine, centre, semi_axes):
    x = world_grid(shape, affine) - centre
    return ((x / np.asarray(semi_axes)) ** 2).sum(-1) <= 1.0


def shell_mask(shape, affine, centre, radius, thickness, max_polar_deg):
    """Curved cartilage-like plate: spherical cap shell of the given thickness (mm)."""
    x = world_grid(shape, affine) - centre
    r = np.linalg.norm(x, axis=-1)
    polar = np.degrees(np.arccos(np.clip(x[..., 2] / np.maximum(r, 1e-9), -1, 1)))
    return (np.abs(r - radius) <= thickness / 2) & (polar <= max_polar_deg)


@pytest.mark.parametrize("oblique", [False, True])
def test_round_trip_marching_cubes_is_near_exact(oblique):
    shape = (70, 60, 80)
    aff = oblique_affine(spacing=(0.6, 0.6, 0.6) if not oblique else (0.5, 0.7, 0.9),
                         angle=0.0 if not oblique else 0.6)
    c = grid_centre(shape, aff)
    truth = ellipsoid_mask(shape, aff, c, (14.0, 11.0, 17.0))
    verts, faces = mc_mesh(truth, aff)
    assert dice(voxelize_mesh(verts, faces, shape, aff), truth) > 0.995


def test_round_trip_with_project_mesher_bone_and_cartilage():
    meshing = pytest.importorskip("kneefm.geometry.meshing")
    aff = oblique_affine(spacing=(0.6, 0.6, 0.6), angle=0.4)
    shape = (90, 80, 100)
    c = grid_centre(shape, aff)
    bone = ellipsoid_mask(shape, aff, c, (20.0, 16.0, 25.0))
    v, f = meshing.mask_to_mesh(bone, aff)
    assert 3000 < len(v) < 5000
    assert dice(voxelize_mesh(v, f, shape, aff), bone) >= 0.97
    plate = shell_mask(shape, aff, c - np.array([0, 0, 20.0]), 40.0, 2.4, 28.0)
    assert not (plate[[0, -1]].any() or plate[:, [0, -1]].any() or plate[..., [0, -1]].any())
    v, f = meshing.mask_to_mesh(plate, aff)
    assert dice(voxelize_mesh(v, f, shape, aff), plate) >= 0.90


def test_round_trip_thin_shell_raw_marching_cubes():
    aff = np.diag([0.6, 0.6, 0.6, 1.0])
    shape = (80, 80, 50)
    c = grid_centre(shape, aff)
    plate = shell_mask(shape, aff, c - np.array([0, 0, 30.0]), 40.0, 2.4, 30.0)
    v, f = mc_mesh(plate, aff)
    assert dice(voxelize_mesh(v, f, shape, aff), plate) >= 0.99


def test_overlaps_go_to_the_smaller_structure():
    shape = (40, 40, 40)
    sph = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=40)
    unit_v, unit_f = np.asarray(sph.vertices), np.asarray(sph.triangles)
    big = (unit_v * 10.0 + 20.0, unit_f)
    small = (unit_v * 4.0 + np.array([20.0, 20.0, 29.0]), unit_f)  # straddles big's surface
    m_big = voxelize_mesh(*big, shape, spacing=(1, 1, 1))
    m_small = voxelize_mesh(*small, shape, spacing=(1, 1, 1))
    overlap = m_big & m_small
    assert overlap.sum() > 50
    lab = voxelize_structures({"FB": big, "FC": small}, shape, spacing=(1, 1, 1),
                              labels={"FB": 1, "FC": 2})
    assert lab.dtype == np.uint8
    assert np.all(lab[overlap] == 2)
    assert (lab == 2).sum() == m_small.sum()
    assert (lab == 1).sum() == m_big.sum() - overlap.sum()
    assert np.all(lab[~(m_big | m_small)] == 0)
    # the rule is about size, not about label value or insertion order
    lab2 = combine_masks({"FC": m_small, "FB": m_big}, {"FB": 7, "FC": 3})
    assert np.all(lab2[overlap] == 3)


def test_bad_inputs_raise_clear_errors():
    verts, faces = torus_mesh(np.zeros(3))
    with pytest.raises(KneeFMError, match="faces index"):
        voxelize_mesh(verts, faces + len(verts), (5, 5, 5))
    with pytest.raises(KneeFMError, match="NaN"):
        voxelize_mesh(np.full_like(verts, np.nan), faces, (5, 5, 5))
    with pytest.raises(KneeFMError, match="singular"):
        voxelize_mesh(verts, faces, (5, 5, 5), np.zeros((4, 4)) + np.eye(4) * [1, 0, 1, 1])
    with pytest.raises(KneeFMError, match="odd"):
        voxelize_mesh(verts, faces, (5, 5, 5), nsamples=2)
    with pytest.raises(KneeFMError, match="distinct"):
        combine_masks({"FB": np.ones((2, 2, 2), bool), "TB": np.ones((2, 2, 2), bool)},
                      {"FB": 1, "TB": 1})



def test_an_open_surface_is_capped_before_voxelising():
    """A torus with a hole cut in it voxelises, capped, as the whole torus but near the hole."""
    verts, faces = torus_mesh(np.zeros(3))
    grid = np.diag([0.5, 0.5, 0.5, 1.0])
    grid[:3, 3] = -7.25                                              # the torus (radius 8.5 mm) in the middle
    whole = voxelize_mesh(verts, faces, (30, 30, 30), grid)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                               # capped: no "not closed" warning
        holed = voxelize_mesh(verts, faces[10:], (30, 30, 30), grid)
    assert whole.sum() > 500 and np.sum(whole != holed) <= 0.01 * whole.sum()


@pytest.mark.parametrize("oblique", [False, True])
def test_cropped_structures_equal_combined_full_grid_masks(oblique):
    """voxelize_structures(_cropped) against combine_masks of whole-grid voxelize_mesh masks: one
    mesh straddles the grid border, one lies outside, two overlap."""
    from kneefm.evaluation.voxelize import voxelize_structures_cropped

    shape = (36, 30, 26)
    aff = oblique_affine() if oblique else np.diag([0.8, 1.0, 1.2, 1.0])
    c = grid_centre(shape, aff)
    sph = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=20)
    unit_v, unit_f = np.asarray(sph.vertices), np.asarray(sph.triangles).astype(np.int64)
    edge = (aff @ np.array([0.0, 15, 13, 1]))[:3]
    meshes = {"FB": torus_mesh(c), "FC": (unit_v * 3.0 + c + [6.0, 0, 0], unit_f),
              "TB": (unit_v * 5.0 + edge, unit_f), "TCM": (unit_v * 2.0 + c + 500.0, unit_f)}
    labels = {"FB": 1, "FC": 2, "TB": 3, "TCM": 4}
    masks = {n: voxelize_mesh(v, f, shape, aff) for n, (v, f) in meshes.items()}
    assert masks["TB"].any() and masks["TB"][0].any() and not masks["TCM"].any()
    assert (masks["FB"] & masks["FC"]).any()
    ref = combine_masks(masks, labels)
    assert np.array_equal(voxelize_structures(meshes, shape, aff, labels), ref)
    lo, box = voxelize_structures_cropped(meshes, shape, aff, labels)
    full = np.zeros(shape, np.uint8)
    full[lo[0]:lo[0] + box.shape[0], lo[1]:lo[1] + box.shape[1], lo[2]:lo[2] + box.shape[2]] = box
    assert np.array_equal(full, ref) and box.size < ref.size
    lo, box = voxelize_structures_cropped({"TCM": meshes["TCM"]}, shape, aff, labels)
    assert box.shape == (0, 0, 0)


def test_inside_cuts_is_the_inner_side_of_each_cut_plane_on_an_oblique_grid():
    from kneefm.evaluation.voxelize import inside_cuts
    from kneefm.geometry.field_of_view import Halfspaces, cut_surface
    from kneefm.geometry.mesh_ops import boundary_planes
    from tests.helpers.meshes import icosphere

    aff = oblique_affine()
    middle = np.array([11.0, 7.0, 11.0]) @ aff[:3, :3].T + aff[:3, 3]
    verts, faces = icosphere(4, 8.0)
    normal = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
    v, f, _ = cut_surface(verts, faces, Halfspaces([normal], [4.0]))
    v = v + middle
    centres, normals = boundary_planes(v, f)
    assert len(centres) == 1
    assert np.degrees(np.arccos(min(1.0, normals[0] @ normal))) < 3      # the cut's plane, out of the cut
    assert 3.0 < (centres[0] - middle) @ normal <= 4.0
    box = (slice(2, 20), slice(0, 15), slice(5, 17))
    idx = np.stack(np.meshgrid(*[np.arange(b.start, b.stop) for b in box], indexing="ij"), -1)
    world = idx @ aff[:3, :3].T + aff[:3, 3]
    got = inside_cuts(v, f, aff, box)
    np.testing.assert_array_equal(got, (world - centres[0]) @ normals[0] <= 0)
    assert 0 < got.sum() < got.size
    assert inside_cuts(verts, faces, aff, box) is None                # closed: nothing to cut
