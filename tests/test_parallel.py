"""kneefm.parallel.parallel_map: the same results in the same order, serial or in workers."""

import pytest

from kneefm.parallel import parallel_map


def _power(base, exponent):
    return base ** exponent


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_parallel_map_keeps_order(n_jobs):
    args = [(b, 3) for b in range(12)]
    assert list(parallel_map(_power, iter(args), n_jobs)) == [b ** 3 for b in range(12)]
