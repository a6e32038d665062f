"""The label map -> Shape pipeline: cache, parallelism, PyG conversion, template choice."""

import numpy as np
import pytest

from kneefm.geometry.meshing import MeshingParams
from kneefm.geometry.pipeline import ShapeParams, prepare_shapes
from kneefm.runs.template import choose_template
from tests.helpers.phantoms import coarse_phantom


@pytest.fixture(scope="module")
def tiny_phantom(tmp_path_factory):
    return coarse_phantom(tmp_path_factory, 4, 3)


PARAMS = ShapeParams(meshing=MeshingParams(target_faces=1200), k=12)


def test_parallel_and_serial_preparation_agree_and_the_cache_is_used(tiny_phantom, tmp_path, monkeypatch):
    ids = tiny_phantom.ids[:2]
    serial = prepare_shapes(tiny_phantom, ids, ("FB", "TCL"), PARAMS, tmp_path, n_jobs=1)
    parallel = prepare_shapes(tiny_phantom, ids, ("FB", "TCL"), PARAMS, None, n_jobs=2)
    for key, shape in serial.items():
        np.testing.assert_allclose(parallel[key].verts, shape.verts)
        np.testing.assert_allclose(np.abs(parallel[key].evecs), np.abs(shape.evecs), atol=1e-8)
        assert shape.subject_id == key[0] and shape.structure == key[1]
    import kneefm.geometry.pipeline as pipeline

    def fail(*a, **k):
        raise AssertionError("recomputed a cached shape")

    monkeypatch.setattr(pipeline, "compute_shape", fail)
    again = prepare_shapes(tiny_phantom, ids, ("FB", "TCL"), PARAMS, tmp_path, n_jobs=1)
    np.testing.assert_array_equal(again[(ids[0], "FB")].faces, serial[(ids[0], "FB")].faces)


def test_shape_converts_to_pyg_data(tiny_phantom):
    shape = prepare_shapes(tiny_phantom, tiny_phantom.ids[:1], ("TCM",), PARAMS)[(tiny_phantom.ids[0], "TCM")]
    data = shape.to_pyg()
    assert data.num_nodes == shape.n_verts and data.pos.shape == (shape.n_verts, 3)
    assert data.face.shape == (3, len(shape.faces)) and data.evecs.shape == (shape.n_verts, 12)
    # every mesh edge appears in both directions
    e = data.edge_index.numpy()
    assert set(map(tuple, e.T)) == set(map(tuple, e[::-1].T))


def test_template_is_a_training_subject_and_configurable(tiny_phantom):
    template = choose_template(tiny_phantom, "auto")
    assert template in tiny_phantom.split_ids("train")
    assert choose_template(tiny_phantom, tiny_phantom.ids[-1]) == tiny_phantom.ids[-1]
    from kneefm.errors import KneeFMError

    with pytest.raises(KneeFMError, match="not a subject"):
        choose_template(tiny_phantom, "nobody")


def test_each_label_map_is_read_once_for_several_structures(tiny_phantom, tmp_path, monkeypatch):
    from kneefm.geometry.pipeline import compute_shape

    reads = []
    original = type(tiny_phantom).read

    def counting_read(self, subject_id, *args, **kwargs):
        reads.append(subject_id)
        return original(self, subject_id, *args, **kwargs)

    monkeypatch.setattr(type(tiny_phantom), "read", counting_read)
    ids = tiny_phantom.ids[:2]
    shapes = prepare_shapes(tiny_phantom, ids, ("TCM", "TCL", "FB"), PARAMS, tmp_path, n_jobs=1)
    assert sorted(reads) == sorted(ids)  # one read per subject, not per structure
    assert list(shapes) == [(sid, s) for sid in ids for s in ("TCM", "TCL", "FB")]
    for (sid, s), shape in shapes.items():
        alone = compute_shape(tiny_phantom, sid, s, PARAMS)  # reads the map itself
        np.testing.assert_array_equal(shape.verts, alone.verts)
        np.testing.assert_array_equal(shape.faces, alone.faces)
        assert shape.structure == s and shape.subject_id == sid
    reads.clear()
    prepare_shapes(tiny_phantom, ids, ("TCM", "TCL", "FB"), PARAMS, tmp_path, n_jobs=1)
    assert reads == []  # all cached: no label map is read
