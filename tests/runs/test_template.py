"""The template choice reads label maps in worker processes and gives the serial choice."""

from __future__ import annotations

import pytest

from kneefm.data.folder import LabelMapFolder
from kneefm.data.phantom import PhantomConfig, generate_phantom
from kneefm.runs.template import choose_template


@pytest.fixture(scope="module")
def phantom(tmp_path_factory):
    root = tmp_path_factory.mktemp("phantom")
    generate_phantom(root, PhantomConfig(n_subjects=6, seed=5, spacing=(1.2, 1.2, 1.2)))
    return LabelMapFolder(root)


def test_template_choice_is_the_same_with_worker_processes(phantom, tmp_path):
    serial = choose_template(phantom, "auto", None, n_jobs=1)
    assert serial in phantom.split_ids("train")
    assert choose_template(phantom, "auto", tmp_path, n_jobs=2) == serial
    assert choose_template(phantom, "auto", tmp_path, n_jobs=2) == serial     # from the cache
