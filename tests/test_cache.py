import numpy as np

from kneefm.cache import atomic_save_npz, cached_npz, content_hash, load_npz


def test_content_hash_changes_with_content_and_parameters():
    a = np.arange(5.0)
    assert content_hash(a, {"k": 1}) == content_hash(a.copy(), {"k": 1})
    assert content_hash(a, {"k": 1}) != content_hash(a, {"k": 2})
    assert content_hash(a) != content_hash(a.astype(np.float32))


def test_cut_off_cache_file_is_recomputed_not_read(tmp_path, caplog):
    calls = []

    def compute():
        calls.append(1)
        return {"x": np.arange(1000.0)}

    out = cached_npz(tmp_path, "key", compute)
    assert len(calls) == 1
    np.testing.assert_array_equal(cached_npz(tmp_path, "key", compute)["x"], out["x"])
    assert len(calls) == 1
    path = tmp_path / "key.npz"
    path.write_bytes(path.read_bytes()[:200])  # cut off mid-write
    again = cached_npz(tmp_path, "key", compute)
    assert len(calls) == 2 and "unreadable" in caplog.text
    np.testing.assert_array_equal(again["x"], out["x"])


def test_atomic_save_leaves_no_temporary_files(tmp_path):
    atomic_save_npz(tmp_path / "a.npz", x=np.zeros(3))
    assert [p.name for p in tmp_path.iterdir()] == ["a.npz"]
    assert load_npz(tmp_path / "a.npz", required=("y",)) is None  # missing key counts as corrupt
