"""DescriptorStore: a run's descriptors read back from the cache, not held; tasks get references."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from kneefm.descriptors import compute_descriptor
from kneefm.descriptors.store import DescriptorRef, DescriptorStore, resolve_descriptor
from kneefm.geometry.build import make_shape
from tests.helpers.meshes import bumpy_ellipsoid


@pytest.fixture(scope="module")
def shapes():
    """Two subjects' shapes of one structure: a bumpy ellipsoid and a stretched copy."""
    v, f = bumpy_ellipsoid(3)
    return {("s0", "FC"): make_shape(v, f, k=12, subject_id="s0", structure="FC"),
            ("s1", "FC"): make_shape(v * np.array([1.1, 0.9, 1.0]), f, k=12, subject_id="s1", structure="FC")}


PARAMS = {"n_times": 8}


def test_cached_store_holds_nothing_and_reads_back_the_exact_descriptors(shapes, tmp_path):
    store = DescriptorStore.compute(shapes, "hks+xyz", PARAMS, tmp_path, n_jobs=1)
    assert store.memory == {}
    assert len(list(tmp_path.glob("desc_*.npz"))) == 2 * len(shapes)     # one file per component and shape
    assert set(store) == set(shapes) and len(store) == 2
    for key, shape in shapes.items():
        expected = compute_descriptor("hks+xyz", shape, **PARAMS)
        np.testing.assert_array_equal(store[key], expected)
        assert store.get(key).shape == (shape.n_verts, 8 + 3)
    assert store.get(("nobody", "FC")) is None and ("nobody", "FC") not in store


def test_a_task_gets_a_small_reference_that_loads_the_same_array(shapes, tmp_path):
    store = DescriptorStore.compute(shapes, "hks", PARAMS, tmp_path)
    key = ("s1", "FC")
    ref = store.source(key)
    assert isinstance(ref, DescriptorRef)
    assert len(pickle.dumps(ref)) < 1000 < store[key].nbytes       # what travels to a worker
    np.testing.assert_array_equal(resolve_descriptor(pickle.loads(pickle.dumps(ref)), shapes[key]), store[key])
    with pytest.raises(KeyError):
        store.source(("nobody", "FC"))


def test_a_deleted_cache_file_is_computed_again(shapes, tmp_path):
    store = DescriptorStore.compute(shapes, "hks", PARAMS, tmp_path)
    before = store[("s0", "FC")]
    for path in tmp_path.glob("desc_*.npz"):
        path.unlink()
    np.testing.assert_array_equal(store[("s0", "FC")], before)


def test_without_a_cache_the_store_holds_the_arrays(shapes):
    store = DescriptorStore.compute(shapes, "hks", PARAMS, cache_dir=None)
    assert set(store.memory) == set(shapes)
    key = ("s0", "FC")
    assert store.source(key) is store.memory[key]                   # a task gets the array itself
    np.testing.assert_array_equal(store[key], compute_descriptor("hks", shapes[key], **PARAMS))
    assert resolve_descriptor(None, shapes[key]) is None
    with pytest.raises(ValueError, match="needs its arrays"):
        DescriptorStore(shapes, "hks")


def test_parallel_compute_writes_the_same_files(shapes, tmp_path):
    serial = DescriptorStore.compute(shapes, "hks", PARAMS, tmp_path / "a", n_jobs=1)
    parallel = DescriptorStore.compute(shapes, "hks", PARAMS, tmp_path / "b", n_jobs=2)
    for key in shapes:
        np.testing.assert_array_equal(serial[key], parallel[key])
