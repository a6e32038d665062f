from pathlib import Path

import numpy as np
import pytest
import pytorch_lightning as pl
import torch
from torch.utils.data import DataLoader

from kneefm.models.pairs import PairDataset, PairSampler, collate_pairs
from kneefm.models.fmnet import FMNet
from kneefm.runs.fmnet_module import FMNetModule, fmap_image


def _module(seed=0, **kw):
    torch.manual_seed(seed)
    return FMNetModule(net=FMNet("resmlp", dict(in_dim=16, width=32, n_blocks=2)),
                       optimizer=lambda p: torch.optim.Adam(p, lr=1e-3), **kw)


def test_fast_dev_run(toy_problem):
    prepared, maps, _ = toy_problem
    train = PairDataset(prepared, maps, n_samples=64, pairs=[(0, 1), (1, 0), (0, 2), (2, 0)])
    val = PairDataset(prepared, maps, n_samples=64, true_maps=maps, pairs=[(1, 2), (2, 1)])
    module = _module(scheduler=lambda opt: torch.optim.lr_scheduler.StepLR(opt, 1, 0.5))
    trainer = pl.Trainer(fast_dev_run=True, accelerator="cpu", logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False)
    trainer.fit(module,
                DataLoader(train, batch_size=2, sampler=PairSampler(len(train)), collate_fn=collate_pairs),
                DataLoader(val, batch_size=2, collate_fn=collate_pairs))
    metrics = trainer.callback_metrics
    for key in ("train/loss", "val/loss", "val/error_mean_mm", "val/hard_error"):
        assert key in metrics and torch.isfinite(metrics[key])


def test_match_and_image(toy_problem):
    prepared, _, _ = toy_problem
    module = _module(k=12)
    C = module.functional_map(prepared[0].shape, prepared[2].shape, prepared[0].descriptor, prepared[2].descriptor)
    assert C.shape == (12, 12) and np.allclose(C.T @ C, np.eye(12), atol=1e-4)
    assert module.training                                # restored after eval-mode prediction
    img = fmap_image(C)
    assert img.dtype == torch.uint8 and img.shape[0] == 3 and img.shape[1] > 100


def _mean_loss(module, batches):
    with torch.no_grad():
        return float(np.mean([module._loss(b, module.net(b)).item() for b in batches]))


@pytest.mark.parametrize("vertex_subset", [False, True])
def test_short_training_lowers_loss(toy_problem, vertex_subset):
    """Training on all vertices or on the sampled subset both lower the loss on all-vertex batches."""
    prepared, maps, _ = toy_problem
    ds = PairDataset(prepared, maps, n_samples=128, seed=0)
    train = PairDataset(prepared, maps, n_samples=128, seed=0, vertex_subset=vertex_subset)
    module = _module(seed=0)
    module.train()
    fixed = [collate_pairs([ds.item(p, epoch=99)]) for p in range(len(ds))]
    before = _mean_loss(module, fixed)
    opt = module.configure_optimizers()
    for step in range(30):
        batch = collate_pairs([train.item(step % len(ds), epoch=step // len(ds))])
        opt.zero_grad()
        loss = module._loss(batch, module.net(batch))
        loss.backward()
        opt.step()
    after = _mean_loss(module, fixed)
    assert after < 0.8 * before, (before, after)


def test_epochs_reach_sampler_and_fmap_image_is_logged(toy_problem, tmp_path):
    from pytorch_lightning.loggers import TensorBoardLogger
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    prepared, maps, _ = toy_problem
    train = PairDataset(prepared, maps, n_samples=32, pairs=[(0, 1), (1, 0)])
    val = PairDataset(prepared, maps, n_samples=32, pairs=[(1, 2)])
    sampler = PairSampler(len(train), seed=0)
    logger = TensorBoardLogger(str(tmp_path), name="fmnet")
    trainer = pl.Trainer(max_epochs=2, accelerator="cpu", logger=logger, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                         log_every_n_steps=1)
    trainer.fit(_module(), DataLoader(train, batch_size=1, sampler=sampler, collate_fn=collate_pairs),
                DataLoader(val, batch_size=1, collate_fn=collate_pairs))
    assert sampler.epoch == 1
    acc = EventAccumulator(logger.log_dir)
    acc.Reload()
    assert "val/fmap" in acc.Tags()["images"] and len(acc.Images("val/fmap")) == 2
    assert "train/loss" in acc.Tags()["scalars"]



def _module_of_config(overrides: list[str]) -> FMNetModule:
    """``kneefm.runs.fmnet.build_module`` on the composed train config (the run's own path)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from kneefm.runs.fmnet import build_module

    conf = Path(__file__).resolve().parents[2] / "conf"
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["method=fmnet", "shape.k=12", "paths.output_dir=/tmp/kneefm-ckpt",
                                                       *overrides])
        OmegaConf.resolve(cfg)
    torch.manual_seed(0)
    return build_module(cfg, in_dim=16)


@pytest.mark.parametrize("overrides", [
    ["model/extractor=edgeconv", "model.extractor.kwargs.width=24", "model.extractor.kwargs.n_layers=2",
     "model.normalization=l1", "model.ridge=0.01"],
    ["model/extractor=gcn", "model.extractor.kwargs.width=24", "model.extractor.kwargs.n_layers=1"],
    ["model.extractor.kwargs.width=20", "model.extractor.kwargs.n_blocks=1"]], ids=["edgeconv", "gcn", "resmlp"])
def test_checkpoint_reloads_any_extractor_from_the_file_alone(toy_problem, tmp_path, overrides):
    """A run's module carries the network's configuration: load_from_checkpoint(path) rebuilds it."""
    prepared, maps, _ = toy_problem
    module = _module_of_config(overrides)
    train = PairDataset(prepared, maps, n_samples=64, pairs=[(0, 1), (1, 0)])
    trainer = pl.Trainer(max_steps=2, accelerator="cpu", logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False)
    trainer.fit(module, DataLoader(train, batch_size=1, sampler=PairSampler(len(train)), collate_fn=collate_pairs))
    path = tmp_path / "fmnet.ckpt"
    trainer.save_checkpoint(path)
    saved = torch.load(path, map_location="cpu", weights_only=True)["hyper_parameters"]
    assert saved["net_kwargs"]["extractor_kwargs"]["in_dim"] == 16 and saved["k"] == 12

    back = FMNetModule.load_from_checkpoint(path)
    assert type(back.net.extractor) is type(module.net.extractor)
    assert back.net.normalization == module.net.normalization and back.net.fmap.ridge == module.net.fmap.ridge
    a, b = module.state_dict(), back.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[key], b[key]) for key in a)
    module.eval(), back.eval()
    with torch.no_grad():
        batch = collate_pairs([train.item(0, epoch=5)])
        out_a, out_b = module(batch), back(batch)
    # same weights (checked bit for bit above); the outputs agree to float32 rounding, which GCN's
    # scatter sums and BLAS's thread-dependent summation order (P is a softmax of them) amplify
    for key in ("C", "A", "B", "P"):
        torch.testing.assert_close(out_a[key], out_b[key], rtol=1e-3, atol=1e-4)
    C = back.functional_map(prepared[0].shape, prepared[1].shape, prepared[0].descriptor, prepared[1].descriptor)
    np.testing.assert_allclose(C, module.functional_map(prepared[0].shape, prepared[1].shape,
                                                        prepared[0].descriptor, prepared[1].descriptor), atol=1e-5)
