"""The learned methods train on the capped, balanced pairs of ``model.max_train_pairs``
(:func:`kneefm.correspondence.pseudo_gt.training_pairs`): FMNet's pair dataset and its ICP
pseudo-ground-truth request, and deep_fmap's step sampler."""

from types import SimpleNamespace

import numpy as np
import pytest
from omegaconf import OmegaConf

from kneefm.correspondence.pseudo_gt import training_pairs


def _cfg(tmp_path, n_train, cap):
    return OmegaConf.create({
        "seed": 3, "n_jobs": 1, "paths": {"cache_dir": str(tmp_path)}, "shape": {"k": 20},
        "method": {"params": {"k": 20}},       # FMNet trains in the basis the matcher maps with
        "model": {"n_train_subjects": n_train, "n_val_pairs": 0, "n_anchors": 50, "n_samples": 40,
                  "batch_size": 1, "supervision": "icp", "train_vertices": "all", "max_train_pairs": cap,
                  "extractor": {"name": "resmlp", "kwargs": {}}}})


@pytest.mark.parametrize("cap", [12, None])
def test_fmnet_trains_on_the_capped_pairs_and_runs_one_icp_per_unordered_pair(toy_problem, tmp_path, monkeypatch,
                                                                              cap):
    import kneefm.runs.fmnet as fmnet

    prepared, maps, _ = toy_problem
    n = 7
    ids = [f"s{i}" for i in range(n)]
    dataset = SimpleNamespace(root=str(tmp_path), split_ids=lambda split: ids if split == "train" else [])
    shape_data = SimpleNamespace(dataset=dataset, template_id="s0", shapes={(i, "FC"): None for i in ids},
                                 descriptors={(i, "FC"): None for i in ids})
    shapes = [prepared[i % 3] for i in range(n)]               # the toy shapes, cycled
    asked = []

    def fake_icp(shape_list, pairs, cache, n_jobs=1):
        asked.extend(pairs)
        return {(i, j): (maps[(i % 3, j % 3)] if i % 3 != j % 3 else np.arange(shapes[i].shape.n_verts))
                for i, j in pairs}

    monkeypatch.setattr(fmnet, "prepare_training_shapes", lambda *a, **k: shapes)
    monkeypatch.setattr(fmnet, "icp_pseudo_ground_truth", fake_icp)
    monkeypatch.setattr(fmnet, "ground_truth_for", lambda ds: None)
    datamodule, _ = fmnet.build_pair_data(_cfg(tmp_path, n, cap), shape_data, "FC")
    expected = training_pairs(n, cap, seed=3)
    assert datamodule.train_set.pairs == expected == sorted(set(asked))
    assert len(expected) == (12 if cap else n * (n - 1))
    assert len({(min(p), max(p)) for p in asked}) == len(expected) // 2     # both directions of each ICP


def test_deep_fmap_steps_draw_only_the_capped_pairs():
    from kneefm.runs.deep_fmap import _Pairs

    pairs = training_pairs(30, 40, seed=0)
    steps = _Pairs(30, 500, seed=1, pairs=pairs)
    drawn = {steps[i] for i in range(len(steps))}
    assert len(steps) == 500 and drawn <= set(pairs) and len(drawn) > 30
    again = _Pairs(30, 500, seed=1, pairs=pairs)
    assert np.array_equal(steps.pairs, again.pairs)
    free = _Pairs(30, 500, seed=1)                          # uncapped: any two different shapes, as before
    assert np.all(free.pairs[:, 0] != free.pairs[:, 1]) and not {free[i] for i in range(500)} <= set(pairs)


@pytest.mark.parametrize("cap,n_icp", [(20, 10), (None, 28)])
def test_deep_fmap_soft_error_asks_for_the_capped_pairs_only(tmp_path, monkeypatch, cap, n_icp):
    import kneefm.runs.deep_fmap as deep

    asked = []
    monkeypatch.setattr(deep, "icp_pseudo_ground_truth", lambda shapes, pairs, cache, n_jobs=1: asked.extend(pairs)
                        or {p: np.zeros(3, dtype=np.int64) for p in pairs})
    monkeypatch.setattr(deep, "anchor_geodesics", lambda s, n, seed, cache: (np.arange(2), np.zeros((2, 3))))
    cfg = OmegaConf.create({"seed": 0, "n_jobs": 1, "paths": {"cache_dir": str(tmp_path)},
                            "model": {"max_train_pairs": cap, "n_anchors": 2, "n_samples": 2,
                                      "soft_error_weight": 1.0}})
    soft = deep._soft_error_data(cfg, [None] * 8, SimpleNamespace(scale=1.0))
    assert len({(min(p), max(p)) for p in asked}) == n_icp
    if cap is None:
        assert soft["pairs"] is None and len(asked) == 56           # every ordered pair, steps drawn freely
    else:
        assert soft["pairs"] == training_pairs(8, cap, seed=0) == sorted(asked)
