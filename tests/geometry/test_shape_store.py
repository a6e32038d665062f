"""ShapeStore: a cohort's shapes read back from the cache on demand, equal to the pipeline's."""

import pickle

import numpy as np
import pytest

from kneefm.errors import KneeFMError
from kneefm.geometry.meshing import MeshingParams
from kneefm.geometry.pipeline import ShapeParams, prepare_shape_store, prepare_shapes
from kneefm.geometry.shape_store import ShapeStore
from tests.helpers.phantoms import coarse_phantom

PARAMS = ShapeParams(meshing=MeshingParams(target_faces=1200), k=12)
STRUCTURES = ("FB", "TB", "TCL")


@pytest.fixture(scope="module")
def phantom(tmp_path_factory):
    return coarse_phantom(tmp_path_factory, 3, 4)


@pytest.fixture(scope="module")
def cached(phantom, tmp_path_factory):
    """The store (2 workers, cold cache) and the cache folder."""
    cache = tmp_path_factory.mktemp("cache")
    return prepare_shape_store(phantom, phantom.ids, STRUCTURES, PARAMS, cache, n_jobs=2, keep=4), cache


def test_the_store_reads_back_exactly_the_pipelines_shapes(phantom, cached):
    store, cache = cached
    shapes = prepare_shapes(phantom, phantom.ids, STRUCTURES, PARAMS, cache)        # all cache hits
    assert list(store) == list(shapes) and len(store) == len(shapes) == 9
    assert store.held is None and len(pickle.dumps(store.files)) < 10_000          # no arrays held
    for key, shape in shapes.items():
        got = store[key]
        for name in ("verts", "faces", "normals", "vertex_areas", "evals", "evecs", "anchor"):
            assert np.array_equal(getattr(got, name), getattr(shape, name)), (key, name)
        assert (got.subject_id, got.structure) == key
    sid = phantom.ids[0]
    assert store[(sid, "FB")].anchor is store[(sid, "TCL")].anchor is not None    # one per subject


def test_at_most_keep_shapes_stay_loaded_and_the_recent_ones_are_not_read_again(phantom, cached):
    store, _ = cached
    keys = list(store)
    first = store[keys[0]]
    for key in keys[1:4]:
        store[key]
    assert store[keys[0]] is first                       # 4 used, keep=4: still loaded
    for key in keys[4:]:
        store[key]
    assert len(store._loaded) == store.keep == 4
    assert store[keys[0]] is not first                   # dropped, read again: an equal new object
    np.testing.assert_array_equal(store[keys[0]].evecs, first.evecs)


def test_a_deleted_cache_file_names_the_file_subject_and_structure(phantom, tmp_path):
    store = prepare_shape_store(phantom, phantom.ids[:1], ("TCL",), PARAMS, tmp_path)
    key = (phantom.ids[0], "TCL")
    store.files[key].unlink()
    with pytest.raises(KneeFMError, match="missing or unreadable") as err:
        store[key]
    assert str(store.files[key]) in str(err.value) and phantom.ids[0] in str(err.value) and "TCL" in str(err.value)


def test_without_a_cache_the_store_holds_the_shapes(phantom):
    store = prepare_shape_store(phantom, phantom.ids[:1], ("TCL",), PARAMS, None)
    key = (phantom.ids[0], "TCL")
    assert store.files is None and store[key] is store.held[key] and key in store
    with pytest.raises(ValueError, match="one of the two"):
        ShapeStore()
