"""Two workers computing the same cache entry at once (Dask or loky workers sharing a cache):
both finish, every read sees a complete file, and no temporary file is left behind."""

from __future__ import annotations

import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from kneefm.cache import atomic_save_npz, cached_npz

N_KEYS = 12
SIZE = 400_000                      # 3.2 MB per entry: a write takes long enough to overlap


def _entry(key_index: int) -> dict[str, np.ndarray]:
    return {"a": np.arange(SIZE, dtype=np.float64) + key_index}


def _compute_all(cache_dir: str, start_at: float, writer: str) -> list[float]:
    """Every key through ``cached_npz`` (``writer="cached"``) or always written again
    (``"atomic"``), starting at ``start_at`` so that both workers write the same files together."""
    time.sleep(max(0.0, start_at - time.time()))
    out = []
    for k in range(N_KEYS):
        if writer == "cached":
            arrays = cached_npz(cache_dir, f"key{k}", lambda k=k: _entry(k), required=("a",))
        else:
            arrays = _entry(k)
            atomic_save_npz(Path(cache_dir) / f"key{k}.npz", **arrays)
        out.append(float(arrays["a"][1]))
    return out


def _read_while(cache_dir: Path, futures) -> tuple[int, int]:
    """Read every entry that exists, directly, until the workers are done: (reads, torn reads)."""
    reads = torn = 0
    while not all(f.done() for f in futures):
        for path in cache_dir.glob("key*.npz"):
            try:
                with np.load(path) as data:
                    a = data["a"]
                ok = a.shape == (SIZE,) and a[1] - a[0] == 1.0
            except FileNotFoundError:
                continue
            except Exception:  # noqa: BLE001 - a partial file, whatever the error
                ok = False
            reads += 1
            torn += not ok
    return reads, torn


def _race(tmp_path: Path, writer: str) -> tuple[list[list[float]], int, int]:
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(2, mp_context=ctx) as pool:
        pool.submit(time.sleep, 0).result()                 # workers started before the clock
        list(pool.map(time.sleep, [0, 0]))
        start_at = time.time() + 1.0
        futures = [pool.submit(_compute_all, str(tmp_path), start_at, writer) for _ in range(2)]
        reads, torn = _read_while(tmp_path, futures)
        results = [f.result() for f in futures]
    return results, reads, torn


def test_two_workers_writing_the_same_entries_never_expose_a_partial_file(tmp_path):
    results, reads, torn = _race(tmp_path, "atomic")
    expected = [float(k + 1) for k in range(N_KEYS)]
    assert results == [expected, expected]
    assert reads > 0 and torn == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f"key{k}.npz" for k in range(N_KEYS))  # no temp files


def test_cached_npz_of_the_same_key_in_two_workers_gives_one_valid_entry(tmp_path):
    results, _, torn = _race(tmp_path, "cached")
    expected = [float(k + 1) for k in range(N_KEYS)]
    assert results == [expected, expected] and torn == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f"key{k}.npz" for k in range(N_KEYS))
    for k in range(N_KEYS):                                  # and a later run reads them back
        hit = cached_npz(tmp_path, f"key{k}", lambda: (_ for _ in ()).throw(AssertionError("recomputed")),
                         required=("a",))
        assert np.array_equal(hit["a"], _entry(k)["a"])
