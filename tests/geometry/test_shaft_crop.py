import numpy as np
import pytest

from kneefm.errors import KneeFMError
from kneefm.geometry.meshing import MeshingParams, mask_to_mesh
from kneefm.geometry.shaft_crop import crop_shaft, fov_cut_face


def _bone(shape=(30, 30, 60), top_cut=True):
    """A column (a 'shaft', radius 6 voxels) on a ball (the 'condyles'), cut by the grid's last z
    slice when ``top_cut`` (as a scan's field of view cuts a femur), else ending 5 slices below it."""
    x, y, z = np.meshgrid(*[np.arange(n) for n in shape], indexing="ij")
    ball = (x - 15) ** 2 + (y - 15) ** 2 + (z - 14) ** 2 <= 10 ** 2
    column = ((x - 15) ** 2 + (y - 15) ** 2 <= 6 ** 2) & (z >= 14) & (z <= (shape[2] - 1 if top_cut else shape[2] - 6))
    column[:, :, -1] = False                  # an empty border slice, as the phantom's label maps keep
    return ball | column


def test_cut_face_is_the_touched_face_with_most_voxels():
    bone = _bone()
    assert fov_cut_face(bone) == (2, 1)
    assert fov_cut_face(_bone(top_cut=False)) is None
    flipped = bone[:, :, ::-1]
    assert fov_cut_face(flipped) == (2, 0)
    assert fov_cut_face(np.moveaxis(bone, 2, 0)) == (0, 1)
    assert fov_cut_face(bone, margin=0) is None            # its end is one slice from the face
    padded = np.zeros((30, 30, 64), dtype=bool)
    padded[:, :, :60] = bone
    assert fov_cut_face(padded) is None                    # 4 empty slices: inside the field of view


@pytest.mark.parametrize("spacing_z", [1.0, 0.7])
def test_shaft_cut_at_the_length_from_the_far_end(spacing_z):
    bone = _bone()
    affine = np.diag([0.5, 0.5, spacing_z, 1.0])
    far = 4                                                       # the ball's lowest slice: 14 - 10
    length = 30.0
    cropped, cut = crop_shaft(bone, affine, length)
    assert cut
    z = np.flatnonzero(cropped.any(axis=(0, 1)))
    assert z[0] == far                                           # the far end is untouched
    assert z[-1] == far + int(np.floor(length / spacing_z))     # the new cut: length_mm along the axis
    # nothing else changed: below the cut the masks agree voxel for voxel
    np.testing.assert_array_equal(cropped[:, :, :z[-1] + 1], bone[:, :, :z[-1] + 1])
    assert not cropped[:, :, z[-1] + 1:].any()


def test_the_same_bone_scanned_upside_down_is_cut_at_the_same_place():
    bone = _bone()
    affine = np.diag([0.5, 0.5, 0.7, 1.0])
    cropped, _ = crop_shaft(bone, affine, 25.0)
    flipped, _ = crop_shaft(bone[:, :, ::-1].copy(), affine, 25.0)
    np.testing.assert_array_equal(flipped[:, :, ::-1], cropped)


def test_short_bones_and_bones_inside_the_field_of_view_are_unchanged():
    bone = _bone()
    affine = np.eye(4)
    same, cut = crop_shaft(bone, affine, 100.0)                  # longer than the 55-slice extent
    assert not cut and same is not None and np.array_equal(same, bone)
    inside = _bone(top_cut=False)
    same, cut = crop_shaft(inside, affine, 10.0)
    assert not cut and np.array_equal(same, inside)


def test_bad_lengths_name_the_structure():
    with pytest.raises(KneeFMError, match="FB.*positive|positive.*FB"):
        crop_shaft(_bone(), np.eye(4), 0.0, structure="FB")
    with pytest.raises(KneeFMError, match="positive"):
        crop_shaft(_bone(), np.eye(4), float("nan"))


def test_meshing_cuts_bones_only():
    bone = _bone()
    affine = np.diag([0.6, 0.6, 0.7, 1.0])
    params = MeshingParams(target_faces=3000, shaft_length_mm=20.0)
    verts, _ = mask_to_mesh(bone, affine, params, structure="FB")
    full, _ = mask_to_mesh(bone, affine, MeshingParams(target_faces=3000), structure="FB")
    # far end at slice 4 (2.8 mm); the cut 20 mm above it, within a voxel and the 0.5 mm blur
    assert verts[:, 2].min() == pytest.approx(full[:, 2].min(), abs=1e-6)
    assert verts[:, 2].max() == pytest.approx(2.8 + 20.0, abs=0.7 + 0.5)
    assert full[:, 2].max() > 40.0
    cartilage, _ = mask_to_mesh(bone, affine, params, structure="FC")      # not a bone: as scanned
    assert cartilage[:, 2].max() == pytest.approx(full[:, 2].max(), abs=1e-6)


def test_meshing_params_from_a_run_config():
    assert MeshingParams.from_config({"target_faces": 5000, "smooth_sigma_mm": 0.3}) == \
        MeshingParams(target_faces=5000, smooth_sigma_mm=0.3)
    assert MeshingParams.from_config({"shaft_length_mm": 60}).shaft_length_mm == 60.0
    assert MeshingParams.from_config(None) == MeshingParams()
