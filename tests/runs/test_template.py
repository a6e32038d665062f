"""The template choice reads label maps in worker processes and gives the serial choice."""

from __future__ import annotations

import pytest

from kneefm.runs.template import choose_template
from tests.helpers.phantoms import coarse_phantom


@pytest.fixture(scope="module")
def phantom(tmp_path_factory):
    return coarse_phantom(tmp_path_factory, 6, 5)


def test_template_choice_is_the_same_with_worker_processes(phantom, tmp_path):
    serial = choose_template(phantom, "auto", None, n_jobs=1)
    assert serial in phantom.split_ids("train")
    assert choose_template(phantom, "auto", tmp_path, n_jobs=2) == serial
    assert choose_template(phantom, "auto", tmp_path, n_jobs=2) == serial     # from the cache
