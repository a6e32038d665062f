"""Shapes cut to the images' common field of view (shape.common_fov_margin_mm)."""

import numpy as np
import pytest

from kneefm.data.phantom.ground_truth import PhantomGroundTruth
from kneefm.errors import KneeFMError
from kneefm.correspondence.common_extent import common_region, cut_to_common_extent, subject_field_of_view
from kneefm.geometry.field_of_view import field_of_view
from kneefm.geometry.meshing import MeshingParams
from kneefm.geometry.pipeline import ShapeParams, prepare_shape_store
from tests.helpers.phantoms import coarse_phantom

PARAMS = ShapeParams(meshing=MeshingParams(target_faces=2000), k=12)
MARGIN = 3.0


@pytest.fixture(scope="module")
def phantom(tmp_path_factory):
    return coarse_phantom(tmp_path_factory, 5, 11)


@pytest.fixture(scope="module")
def stores(phantom, tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    whole = prepare_shape_store(phantom, phantom.ids, ("FB", "FC"), PARAMS, cache)
    template = phantom.ids[0]
    cut = cut_to_common_extent(phantom, whole, template, MARGIN, PARAMS.k, cache)
    return whole, cut, template, cache


def _to_template(points, T):
    """Subject points (m, 3) -> the template's frame, T (4, 4) template -> subject."""
    return (points - T[:3, 3]) @ T[:3, :3]


def test_every_kept_template_vertex_lies_inside_every_image_and_subjects_are_cut_alike(phantom, stores):
    from kneefm.correspondence.knee_frame import knee_alignment

    whole, cut, template, _ = stores
    T = {sid: knee_alignment(whole[(template, "FB")].anchor, whole[(sid, "FB")].anchor) for sid in phantom.ids}
    T[template] = np.eye(4)
    fovs = {}
    for sid in phantom.ids:                       # the boxes from the label maps themselves
        label_map = phantom.read(sid)
        fovs[sid] = field_of_view(label_map.affine, label_map.labels.shape, MARGIN)
    kept = cut[(template, "FB")].verts
    assert 0.5 * whole[(template, "FB")].n_verts < len(kept) < whole[(template, "FB")].n_verts
    for sid in phantom.ids:
        moved = kept @ T[sid][:3, :3].T + T[sid][:3, 3]
        assert fovs[sid].depth(moved).min() >= -1e-9, sid
    omega = common_region(fovs, T)
    for sid in phantom.ids[1:]:
        s_whole, s_cut = whole[(sid, "FB")], cut[(sid, "FB")]
        assert s_cut.n_verts < s_whole.n_verts
        assert omega.contains(_to_template(s_cut.verts, T[sid])).all()
        gone = ~np.isin(s_whole.verts.view("f8,f8,f8"), s_cut.verts.view("f8,f8,f8")).ravel()
        # every vertex dropped is outside, or inside with each of its triangles crossing the cut
        inside = omega.contains(_to_template(s_whole.verts, T[sid]))
        crossing = ~inside[s_whole.faces].all(axis=1)
        for v in np.flatnonzero(gone & inside):
            assert crossing[(s_whole.faces == v).any(axis=1)].all()
        assert np.sum(gone & inside) < 0.1 * np.sum(gone)


def test_the_cut_falls_at_one_anatomical_level(phantom, stores):
    """Against the phantom's ground truth: the femur's top, in the canonical frame, varies with
    where each image ends when whole and lies within a few mm across subjects when cut."""
    whole, cut, _, _ = stores
    gt = PhantomGroundTruth(phantom.root)

    def tops(store):
        return np.array([gt.to_canonical(store[(sid, "FB")].verts, sid)[:, 2].max() for sid in phantom.ids])

    whole_tops, cut_tops = tops(whole), tops(cut)
    assert np.ptp(cut_tops) < 0.4 * np.ptp(whole_tops)
    # the same level in mm from the joint is a slightly different canonical level per size
    assert cut_tops.max() < whole_tops.min() + MARGIN


def test_shapes_inside_every_image_are_kept_and_cut_ones_get_a_spectrum(phantom, stores):
    whole, cut, template, cache = stores
    for sid in phantom.ids:
        assert cut.files[(sid, "FC")] == whole.files[(sid, "FC")]            # the cartilage is left whole
        assert cut.files[(sid, "FB")].name.startswith(whole.files[(sid, "FB")].stem + "_fov_")
        assert cut.files[(sid, "FB")].is_file()
        shape = cut[(sid, "FB")]
        gram = shape.evecs.T @ (shape.vertex_areas[:, None] * shape.evecs)
        np.testing.assert_allclose(gram, np.eye(PARAMS.k), atol=1e-8)
        assert abs(shape.evals[0]) < 1e-8 and np.all(np.diff(shape.evals) >= -1e-12)
        np.testing.assert_array_equal(shape.anchor, whole[(sid, "FB")].anchor)
        # outward orientation kept: the normals point away from the bone's centre, as the whole mesh's do
        centre = whole[(sid, "FB")].verts.mean(axis=0)
        assert np.mean(np.einsum("ij,ij->i", shape.normals, shape.verts - centre) > 0) > 0.9
    again = cut_to_common_extent(phantom, whole, template, MARGIN, PARAMS.k, cache)   # from the cache
    assert again.files == cut.files


def test_held_shapes_are_cut_like_cached_ones(phantom, stores):
    whole, cut, template, _ = stores
    held = prepare_shape_store(phantom, phantom.ids, ("FB", "FC"), PARAMS, None)
    cut_held = cut_to_common_extent(phantom, held, template, MARGIN, PARAMS.k, None)
    for key in cut:
        np.testing.assert_allclose(cut_held[key].verts, cut[key].verts)
        np.testing.assert_array_equal(cut_held[key].faces, cut[key].faces)


def test_datasets_without_images_or_bones_get_a_clear_error(phantom, stores, tmp_path):
    whole, cut, template, _ = stores

    class Meshes:
        ids = phantom.ids

        def surface(self, subject_id, structure):
            raise AssertionError("not read")

    with pytest.raises(KneeFMError, match="no images"):
        subject_field_of_view(Meshes(), phantom.ids[0], tmp_path)
    whole.anchors[phantom.ids[2]] = None
    try:
        with pytest.raises(KneeFMError, match="1 subject"):
            cut_to_common_extent(phantom, whole, template, MARGIN, PARAMS.k, None)
    finally:
        whole.anchors[phantom.ids[2]] = cut[(phantom.ids[2], "FB")].anchor
