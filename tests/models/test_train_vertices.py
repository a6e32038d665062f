import pytest
from omegaconf import OmegaConf

from kneefm.errors import KneeFMError
from kneefm.runs.fmnet import train_on_subset


def _cfg(mode, extractor):
    return OmegaConf.create({"model": {"train_vertices": mode, "extractor": {"name": extractor}}})


@pytest.mark.parametrize("mode,extractor,expected", [("auto", "resmlp", True), ("auto", "edgeconv", False),
                                                     ("auto", "gcn", False), ("all", "resmlp", False),
                                                     ("sampled", "resmlp", True), ("all", "edgeconv", False)])
def test_train_vertices_modes(mode, extractor, expected):
    assert train_on_subset(_cfg(mode, extractor)) is expected


def test_train_vertices_errors():
    with pytest.raises(KneeFMError, match="mesh GNN"):
        train_on_subset(_cfg("sampled", "edgeconv"))
    with pytest.raises(KneeFMError, match="train_vertices"):
        train_on_subset(_cfg("some", "resmlp"))
