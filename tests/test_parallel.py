"""kneefm.parallel.parallel_map: the same results in the same order, serial, in loky workers or on
the workers of a Dask cluster (a LocalCluster started by the backend, or one reached by address)."""

import os

import pytest

from kneefm import parallel
from kneefm.errors import KneeFMError
from kneefm.parallel import active_backend, parallel_backend, parallel_map, worker_count


def _power(base, exponent):
    return base ** exponent


def _pid_after(i, seconds):
    """``(i, pid)``, the later items faster: results arrive out of order and must be reordered."""
    import time

    time.sleep(seconds)
    return i, os.getpid()


def _fail_on(i, bad):
    if i == bad:
        raise KneeFMError(f"item {i} is bad")
    return i


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_parallel_map_keeps_order(n_jobs):
    args = [(b, 3) for b in range(12)]
    assert list(parallel_map(_power, iter(args), n_jobs)) == [b ** 3 for b in range(12)]


def test_worker_count_follows_joblib():
    cores = os.cpu_count() or 1
    assert worker_count(3) == 3 and worker_count(-1) == cores and worker_count(-2) == max(1, cores - 1)
    with pytest.raises(KneeFMError, match="n_jobs=0"):
        worker_count(0)


def test_serial_under_dask_starts_no_cluster():
    with parallel_backend("dask", None, 2):
        assert active_backend() == "dask"
        assert list(parallel_map(_power, [(b, 2) for b in range(5)], 1)) == [0, 1, 4, 9, 16]
        assert parallel._active.client is None          # n_jobs=1 runs here: nothing was started
    assert active_backend() == "loky"


def test_unknown_backend_is_named():
    with parallel_backend("ray", None, 2), pytest.raises(KneeFMError, match="parallel.backend=ray"):
        parallel_map(_power, [(1, 1)], 2)


def test_unreachable_scheduler_is_named(monkeypatch):
    pytest.importorskip("dask.distributed")
    monkeypatch.setattr(parallel, "CONNECT_TIMEOUT_S", 2)
    with parallel_backend("dask", "tcp://127.0.0.1:9", 2), \
            pytest.raises(KneeFMError, match=r"parallel.address=tcp://127.0.0.1:9: no Dask scheduler"):
        parallel_map(_power, [(1, 1)], 2)


@pytest.mark.timeout(180)
def test_dask_local_cluster_keeps_order_runs_in_workers_and_closes():
    pytest.importorskip("dask.distributed")
    args = [(i, 0.3 if i < 3 else 0.0) for i in range(10)]
    with parallel_backend("dask", None, 2):
        out = list(parallel_map(_pid_after, args, 2))
        cluster = parallel._active.cluster
        assert cluster is not None and len(cluster.workers) == 2
        again = list(parallel_map(_power, [(b, 3) for b in range(12)], 2))   # the same cluster, reused
        assert parallel._active.cluster is cluster
        with pytest.raises(KneeFMError, match="item 4 is bad"):          # a worker's error reaches the caller
            list(parallel_map(_fail_on, [(i, 4) for i in range(6)], 2))
    assert [i for i, _ in out] == list(range(10))
    pids = {pid for _, pid in out}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    assert again == [b ** 3 for b in range(12)]
    assert cluster.status.name == "closed" and parallel._active.client is None


@pytest.mark.timeout(180)
def test_dask_cluster_at_an_address():
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with parallel_backend("dask", cluster.scheduler_address, 1):
            assert list(parallel_map(_power, [(b, 3) for b in range(12)], -1)) == [b ** 3 for b in range(12)]
            assert parallel._active.cluster is None                     # connected, not started
        assert cluster.status.name == "running" and len(cluster.workers) == 2   # not ours: it stays up
