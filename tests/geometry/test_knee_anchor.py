"""Knee anchor points: a farthest-point sample of the bone surfaces that moves with the scan."""

import numpy as np
import pytest

from kneefm.data.folder import LabelMapFolder
from kneefm.errors import KneeFMError
from kneefm.geometry.knee_anchor import anchor_points_from_masks, anchor_points_from_surfaces, sample_anchor_points
from kneefm.geometry.pipeline import ShapeParams, prepare_anchor, prepare_shapes
from kneefm.geometry.meshing import MeshingParams
from tests.helpers.meshes import rotation
from tests.helpers.phantoms import coarse_phantom


def _masks():
    """Two boxes with a notch (no symmetry) on a 40^3 grid."""
    x, y, z = np.meshgrid(*[np.arange(40)] * 3, indexing="ij")
    a = (x > 5) & (x < 20) & (y > 8) & (y < 30) & (z > 4) & (z < 35) & ~((x > 14) & (y > 24))
    b = (x > 22) & (x < 34) & (y > 10) & (y < 26) & (z > 10) & (z < 28)
    return [a, b]


def test_a_rotated_affine_moves_the_anchor_and_the_knees_alignment_with_it():
    """The anchor of a rotated scan samples the rotated surface (near-ties may pick other points of
    it), and the alignment of the two anchors recovers the motion."""
    from kneefm.correspondence.knee_frame import knee_alignment
    from scipy.spatial import cKDTree

    affine = np.diag([0.7, 0.7, 0.9, 1.0])
    M = np.eye(4)
    M[:3, :3] = rotation([1.0, -2.0, 0.5], 37.0)
    M[:3, 3] = [12.0, -40.0, 7.0]
    P = anchor_points_from_masks(_masks(), affine, n_points=300)
    Q = anchor_points_from_masks(_masks(), M @ affine, n_points=300)
    assert P.shape == Q.shape == (300, 3)
    moved = P @ M[:3, :3].T + M[:3, 3]
    assert np.max(cKDTree(Q).query(moved)[0]) < 2.0            # the same surface, sampled alike
    T = knee_alignment(P, Q)                                   # boxes slide a little: samples differ
    turn = np.degrees(np.arccos(np.clip((np.trace(T[:3, :3] @ M[:3, :3].T) - 1) / 2, -1, 1)))
    assert turn < 0.2 and np.linalg.norm(T[:3, 3] - M[:3, 3]) < 0.1


def test_anchor_points_lie_on_the_bone_surfaces():
    """Every point is within a voxel (Chebyshev) of a mask voxel and of a background voxel."""
    from scipy.spatial import cKDTree

    P = anchor_points_from_masks(_masks(), np.eye(4), n_points=200, spacing_mm=1.0)
    a, b = _masks()
    to_mask = cKDTree(np.argwhere(a | b)).query(P, p=np.inf)[0]
    to_background = cKDTree(np.argwhere(~(a | b))).query(P, p=np.inf)[0]
    assert len(P) == 200 and to_mask.max() <= 1.0 and to_background.max() <= 1.0


def test_the_sample_does_not_depend_on_the_point_order():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(2000, 3)) * [30.0, 10.0, 5.0]
    a = sample_anchor_points(P, 100)
    b = sample_anchor_points(P[rng.permutation(len(P))], 100)
    np.testing.assert_array_equal(a, b)
    surfaces = anchor_points_from_surfaces([(P[:1000], None), (P[1000:], None)], 100)
    np.testing.assert_array_equal(surfaces, a)


def test_an_empty_bone_is_an_error():
    with pytest.raises(KneeFMError, match="empty"):
        anchor_points_from_masks([np.zeros((10, 10, 10), bool)], np.eye(4))
    with pytest.raises(KneeFMError, match="anchor points"):
        sample_anchor_points(np.full((10, 3), np.nan), 5)


@pytest.fixture(scope="module")
def tiny_phantom(tmp_path_factory):
    return coarse_phantom(tmp_path_factory, 2, 5)


def test_every_shape_of_a_subject_carries_its_cached_anchor(tiny_phantom, tmp_path):
    params = ShapeParams(meshing=MeshingParams(target_faces=1500), k=10)
    sid = tiny_phantom.ids[0]
    shapes = prepare_shapes(tiny_phantom, [sid], ("FC", "TCM"), params, tmp_path)
    fc, tcm = shapes[(sid, "FC")], shapes[(sid, "TCM")]
    assert fc.anchor is not None and fc.anchor.shape[1] == 3 and len(fc.anchor) > 100
    np.testing.assert_array_equal(fc.anchor, tcm.anchor)
    assert len(list((tmp_path / "shapes").glob("anchor_*.npz"))) == 1
    np.testing.assert_array_equal(prepare_anchor(tiny_phantom, sid, tmp_path), fc.anchor)   # from the cache
    # the points lie on the bones: within about a voxel (1.2 mm) of the FB or TB mesh surface
    from kneefm.correspondence.surface_points import closest_points_on_surface

    bones = prepare_shapes(tiny_phantom, [sid], ("FB", "TB"), params, tmp_path)
    gap = np.min([np.linalg.norm(closest_points_on_surface(b.verts, b.faces, fc.anchor).positions(b.verts, b.faces)
                                 - fc.anchor, axis=1)
                  for b in (bones[(sid, "FB")], bones[(sid, "TB")])], axis=0)
    assert np.median(gap) < 0.6 and gap.max() < 2.5


def test_a_dataset_without_bone_labels_has_no_anchor(tiny_phantom, tmp_path):
    cartilage_only = LabelMapFolder(tiny_phantom.root, labels={"FC": 2, "TCM": 4, "TCL": 5})
    assert prepare_anchor(cartilage_only, cartilage_only.ids[0], tmp_path) is None
