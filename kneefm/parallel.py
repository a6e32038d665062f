"""Ordered parallel map over worker processes, serial when ``n_jobs == 1``.

Every per-subject step of a run (meshing and spectra, descriptors, anchor geodesics, ICP
pseudo-ground-truth pairs, template-to-subject matching and scoring) goes through
:func:`parallel_map`. Where its tasks run is the *backend*, chosen around a run with
:func:`parallel_backend` (``train.py``: ``parallel.backend``, ``parallel.address``, ``n_jobs``):

- ``loky`` (the default): joblib's loky worker processes on this machine, ``n_jobs`` of them;
- ``dask``: the same tasks on the workers of a ``dask.distributed`` cluster through joblib's Dask
  backend: the scheduler at ``address`` (``tcp://host:8786``), or, without one, a
  ``LocalCluster`` of ``n_jobs`` single-threaded worker processes started at the first parallel
  map and closed when the block ends. The cluster's workers run every task (joblib's Dask
  backend ignores ``n_jobs`` except that ``n_jobs == 1`` stays serial here).

Results come back in input order on either backend, and each task is the same function on the
same arguments in another process: a run's registration is the same, bit for bit
(``tests/runs/test_dask_backend.py``: loky and a LocalCluster of two workers).
Workers write shapes and descriptors to the (shared) cache themselves, atomically
(:func:`kneefm.cache.atomic_write`), so a lost worker costs only its unfinished tasks: the
scheduler re-runs them elsewhere, and a run started again finds the finished ones cached.
"""

from __future__ import annotations

import logging
import os
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator

from kneefm.errors import KneeFMError

log = logging.getLogger(__name__)

#: the values of ``parallel.backend``
BACKENDS = ("loky", "dask")
#: how long a Dask client waits for the scheduler at ``parallel.address``
CONNECT_TIMEOUT_S = 30


@dataclass
class _Backend:
    """The backend :func:`parallel_map` uses; the Dask client / cluster once started."""

    name: str = "loky"
    address: str | None = None
    n_workers: int = 1
    client: Any = None
    cluster: Any = None

    def close(self) -> None:
        for part in (self.client, self.cluster):
            if part is not None:
                try:
                    part.close()
                except Exception as exc:  # noqa: BLE001 - closing must not hide the run's own outcome
                    log.warning("closing the Dask %s failed: %s", type(part).__name__, exc)
        self.client = self.cluster = None


_active = _Backend()


def worker_count(n_jobs: int) -> int:
    """Worker processes for ``n_jobs`` in joblib's convention: ``n >= 1`` -> n, ``-1`` -> one per
    core, ``-2`` -> all cores but one, ...; ``0`` is an error."""
    n_jobs = int(n_jobs)
    if n_jobs == 0:
        raise KneeFMError("n_jobs=0 is not allowed: expected a number of workers >= 1, or -1 for one per core")
    return n_jobs if n_jobs > 0 else max(1, (os.cpu_count() or 1) + 1 + n_jobs)


@contextmanager
def parallel_backend(backend: str = "loky", address: str | None = None, n_workers: int = 1) -> Iterator[None]:
    """Run the :func:`parallel_map` calls made inside the block on ``backend`` (module docstring).

    Nothing is started on entry: a Dask cluster (``LocalCluster(n_workers)`` where ``address`` is
    None) or the connection to ``address`` is made by the first ``parallel_map`` with
    ``n_jobs != 1``, so a run stopped by a settings error starts none; it is closed on exit.
    Blocks nest (the inner one wins while it lasts)."""
    global _active
    previous, _active = _active, _Backend(str(backend), None if address is None else str(address), int(n_workers))
    try:
        yield
    finally:
        _active.close()
        _active = previous


def active_backend() -> str:
    """The name of the backend :func:`parallel_map` uses now (``loky`` outside any block)."""
    return _active.name


def _dask_client(backend: _Backend):
    """The Dask client of ``backend``, connected (or its ``LocalCluster`` started) on first use."""
    if backend.client is not None:
        return backend.client
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:
        raise KneeFMError(f"parallel.backend=dask needs dask.distributed ({exc}): pip install 'dask[distributed]'") \
            from None
    logging.getLogger("distributed").setLevel(logging.WARNING)   # not an INFO line per worker, client and comm
    if backend.address:
        try:
            backend.client = Client(backend.address, timeout=f"{CONNECT_TIMEOUT_S}s", set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise KneeFMError(f"parallel.address={backend.address}: no Dask scheduler answered within "
                              f"{CONNECT_TIMEOUT_S} s ({exc})") from None
        log.info("Dask: connected to %s (%d worker threads)", backend.address,
                 sum(backend.client.ncores().values()))
    else:
        n = worker_count(backend.n_workers)
        # like loky's workers: single-threaded processes (the nanny sets OMP / MKL / OpenBLAS
        # threads to 1) and no memory limit of Dask's own
        backend.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, memory_limit=0,
                                       dashboard_address=None, silence_logs=logging.WARNING)
        backend.client = Client(backend.cluster, set_as_default=False)
        log.info("Dask: LocalCluster of %d worker processes at %s", n, backend.cluster.scheduler_address)
    return backend.client


def parallel_map(fn: Callable, arguments: Iterable[tuple], n_jobs: int = 1) -> Iterator:
    """``fn(*args)`` for each tuple of ``arguments``, yielded in input order as results arrive.

    ``n_jobs == 1`` runs in this process (no pickling, no worker start-up), whatever the backend;
    otherwise the active backend's workers (:func:`parallel_backend`): loky's ``n_jobs`` workers
    (``-1``: one per core), which limit each worker's BLAS / OpenMP threads so that workers do not
    oversubscribe the cores, or every worker of the Dask cluster. Lazy: wrap it in
    :func:`kneefm.progress.progress`. ``fn`` and the arguments must be picklable (module-level
    functions, ``functools.partial`` of them)."""
    if n_jobs == 1:
        return (fn(*args) for args in arguments)
    from joblib import Parallel, delayed, parallel_config

    backend = _active
    if backend.name == "loky":
        return Parallel(n_jobs=n_jobs, return_as="generator")(delayed(fn)(*args) for args in arguments)
    if backend.name != "dask":
        raise KneeFMError(f"parallel.backend={backend.name} is not one of the choices: expected one of "
                          + " | ".join(BACKENDS))
    client = _dask_client(backend)
    # the backend object is bound when Parallel is built: the generator keeps it after the block
    with parallel_config(backend="dask", client=client):
        return Parallel(n_jobs=-1, return_as="generator")(delayed(fn)(*args) for args in arguments)
