"""Ordered parallel map over worker processes (joblib / loky), serial when ``n_jobs == 1``."""

from __future__ import annotations

from typing import Callable, Iterable, Iterator


def parallel_map(fn: Callable, arguments: Iterable[tuple], n_jobs: int = 1) -> Iterator:
    """``fn(*args)`` for each tuple of ``arguments``, yielded in input order as results arrive.

    ``n_jobs == 1`` runs in this process (no pickling, no worker start-up); otherwise joblib's
    loky workers (``-1``: one per core), which limit each worker's BLAS / OpenMP threads so that
    workers do not oversubscribe the cores. Lazy: wrap it in :func:`kneefm.progress.progress`.
    """
    if n_jobs == 1:
        return (fn(*args) for args in arguments)
    from joblib import Parallel, delayed

    return Parallel(n_jobs=n_jobs, return_as="generator")(delayed(fn)(*args) for args in arguments)
