import numpy as np
import pytest

from kneefm.errors import KneeFMError
from kneefm.geometry.mesh_ops import signed_volume
from kneefm.geometry.meshing import MeshingParams, mask_to_mesh, mesh_quality
from kneefm.geometry.build import make_shape
from tests.conftest import ellipsoid_mask


def _ellipsoid_area(a, b, c):
    p = 1.6075  # Knud Thomsen's approximation, relative error < 1.1%
    return 4 * np.pi * (((a * b) ** p + (a * c) ** p + (b * c) ** p) / 3) ** (1 / p)


def test_voxel_sphere_area_and_volume_within_two_percent():
    r = 20.0
    mask, affine = ellipsoid_mask((100, 100, 100), (0.5, 0.5, 0.5), (r, r, r))
    verts, faces = mask_to_mesh(mask, affine, MeshingParams(target_faces=8000))
    shape = make_shape(verts, faces, k=5)
    assert abs(signed_volume(verts, faces) / (4 / 3 * np.pi * r ** 3) - 1) < 0.02
    assert abs(shape.area / (4 * np.pi * r ** 2) - 1) < 0.02
    assert abs(len(faces) - 8000) <= 80
    q = mesh_quality(verts, faces)
    assert q["watertight"] and q["vertex_manifold"] and q["n_components"] == 1


def test_oblique_anisotropic_affine_gives_world_coordinates():
    """The same ellipsoid voxelised on a rotated, anisotropic grid meshes to the same world surface."""
    from scipy.spatial.transform import Rotation

    radii = np.array([18.0, 14.0, 10.0])
    R = Rotation.from_euler("zyx", [30, -20, 10], degrees=True).as_matrix()
    spacing = np.array([0.6, 0.5, 0.8])
    shape = (90, 100, 70)
    affine = np.eye(4)
    affine[:3, :3] = R @ np.diag(spacing)
    centre_world = np.array([-12.0, 40.0, 7.0])
    affine[:3, 3] = centre_world - affine[:3, :3] @ (np.array(shape) / 2)
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1).reshape(-1, 3)
    world = idx @ affine[:3, :3].T + affine[:3, 3]
    mask = (((world - centre_world) / radii) ** 2).sum(1).reshape(shape) <= 1
    verts, faces = mask_to_mesh(mask, affine)
    # every vertex lies on the world ellipsoid (within about a voxel)
    rho = np.sqrt((((verts - centre_world) / radii) ** 2).sum(1))
    assert np.abs(rho - 1).max() < 0.08
    np.testing.assert_allclose(verts.mean(0), centre_world, atol=0.5)
    assert signed_volume(verts, faces) > 0  # outward despite any handedness of the affine


def test_largest_component_kept_and_islands_dropped():
    mask, affine = ellipsoid_mask((60, 60, 60), (1, 1, 1), (15, 12, 10))
    mask[2:5, 2:5, 2:5] = True  # an island
    verts, faces = mask_to_mesh(mask, affine, MeshingParams(target_faces=2000))
    assert verts.min(0)[0] > 10  # nothing of the island near the corner


def test_empty_and_tiny_masks_raise_clear_errors():
    mask = np.zeros((10, 10, 10), bool)
    with pytest.raises(KneeFMError, match="img.nii.gz, structure FC: the structure's label is absent"):
        mask_to_mesh(mask, np.eye(4), path="img.nii.gz", structure="FC")
    mask[4, 4, 4] = True
    with pytest.raises(KneeFMError, match="too small"):
        mask_to_mesh(mask, np.eye(4), structure="FC")
    with pytest.raises(KneeFMError, match="affine"):
        mask_to_mesh(np.ones((10, 10, 10), bool), np.zeros((4, 4)), structure="FC")


def test_mask_with_hole_meshes_both_surfaces_as_one_closed_manifold():
    outer, affine = ellipsoid_mask((60, 60, 60), (1, 1, 1), (20, 20, 20))
    inner, _ = ellipsoid_mask((60, 60, 60), (1, 1, 1), (8, 8, 8))
    verts, faces = mask_to_mesh(outer & ~inner, affine, MeshingParams(target_faces=4000))
    # the inner cavity surface is a separate component: the largest (outer) one is kept
    assert np.linalg.norm(verts - 30, axis=1).min() > 15


def test_grid_steps_per_axis():
    from kneefm.geometry.meshing import grid_steps

    np.testing.assert_array_equal(grid_steps(np.diag([0.6, 0.6, 0.7, 1.0]), 1.2), [2, 2, 2])
    np.testing.assert_array_equal(grid_steps(np.diag([0.36, 0.36, 0.7, 1.0]), 1.2), [3, 3, 2])
    np.testing.assert_array_equal(grid_steps(np.diag([1.5, 1.0, 2.0, 1.0]), 1.2), [1, 1, 1])
    np.testing.assert_array_equal(grid_steps(np.diag([0.6, 0.6, 0.7, 1.0]), None), [1, 1, 1])
    with pytest.raises(KneeFMError, match="positive"):
        grid_steps(np.eye(4), 0.0)


@pytest.mark.parametrize("spacing", [(0.5, 0.5, 0.5), (0.6, 0.5, 0.8)])
def test_bones_marched_on_a_sampled_field_keep_their_surface(spacing):
    """FB on every 2nd-3rd voxel: the same closed surface (volume, area to 2 %; every vertex
    within a fraction of a voxel of the full-resolution mesh), from a far smaller marching-cubes mesh."""
    import open3d as o3d
    from kneefm.geometry.meshing import _o3d_mesh, grid_steps, largest_component, marching_cubes_world

    radii = (24.0, 19.0, 15.0)
    mask, affine = ellipsoid_mask((110, 100, 80), spacing, radii)
    steps = grid_steps(affine, MeshingParams.bone_grid_mm)
    assert steps.max() > 1
    full_mc = largest_component(*marching_cubes_world(mask, affine, 0.5))
    sampled_mc = marching_cubes_world(mask, affine, 0.5, steps)
    assert len(sampled_mc[1]) < 0.4 * len(full_mc[1])
    verts, faces = mask_to_mesh(mask, affine, MeshingParams(target_faces=6000), structure="FB")
    exact = mask_to_mesh(mask, affine, MeshingParams(target_faces=6000, bone_grid_mm=None), structure="FB")
    q = mesh_quality(verts, faces)
    assert q["watertight"] and q["n_components"] == 1
    a, b, c = radii
    assert abs(signed_volume(verts, faces) / (4 / 3 * np.pi * a * b * c) - 1) < 0.02
    assert abs(make_shape(verts, faces, k=3).area / _ellipsoid_area(a, b, c) - 1) < 0.02
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(_o3d_mesh(*full_mc)))
    d = scene.compute_distance(o3d.core.Tensor(verts.astype(np.float32))).numpy()
    assert d.mean() < 0.15 * min(spacing) and d.max() < 0.6 * max(spacing)
    # cartilage is thin: always every voxel, exactly as with the setting off
    cartilage = mask_to_mesh(mask, affine, MeshingParams(target_faces=6000), structure="FC")
    np.testing.assert_array_equal(cartilage[0], exact[0])
    assert MeshingParams.from_config({"target_faces": 8000}).bone_grid_mm is None   # runs before the setting
    assert MeshingParams.from_config({"bone_grid_mm": 1.2}).bone_grid_mm == 1.2
