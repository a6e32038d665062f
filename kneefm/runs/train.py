"""``run(cfg)``: one correspondence (and, for learned methods, training) run from a Hydra config.

Steps: checks of the settings, files and folders before any work
(:mod:`kneefm.runs.config_schema`, :mod:`kneefm.runs.preflight`) -> dataset (the phantom is
generated on first use) -> shapes and descriptors (cached) -> [train FMNet] -> template-to-subject
maps through :class:`CorrespondenceModule` (outputs, TensorBoard) -> callbacks (e.g. SSMs). A
registration already computed with the same data, method, template, shapes, seed and code
(:mod:`kneefm.runs.registration_cache`) is reused (``reuse_registration``): the run then loads no
shapes, writes the cached ``registered.npz`` and ``metrics.json`` and runs only the SSM stage, so
sweeps over SSM settings cost only that.
"""

from __future__ import annotations

import importlib
import logging
from pathlib import Path

import hydra
import numpy as np
import pytorch_lightning as pl
from omegaconf import DictConfig, OmegaConf

from kneefm.callbacks import RegistrationCallback
from kneefm.correspondence.matchers import get_matcher, matcher_class
from kneefm.geometry.meshing import MeshingParams
from kneefm.geometry.pipeline import ShapeParams
from kneefm.runs.config_schema import validate_config
from kneefm.runs.correspondence_module import CorrespondenceModule, scalar_metrics
from kneefm.runs.datasets import build_dataset, ground_truth_for
from kneefm.runs.evaluate import write_run_record
from kneefm.runs.outputs import write_metrics
from kneefm.runs.preflight import preflight
from kneefm.runs.registration_cache import (correspondence_modules, load_registration, registration_key,
                                            subject_splits)
from kneefm.runs.shape_data import DescriptorSpec, ShapeDataModule
from kneefm.ssm.registered import RegisteredSet
from kneefm.structures import parse_structures

log = logging.getLogger(__name__)


def shape_params_from(cfg: DictConfig) -> ShapeParams:
    return ShapeParams(meshing=MeshingParams.from_config(cfg.shape), k=int(cfg.shape.k))


#: trainable methods -> (module, function) that trains one and returns its matcher
TRAINERS = {"fmnet": ("kneefm.runs.fmnet", "train_fmnet_matcher"),
            "deep_fmap": ("kneefm.runs.deep_fmap", "train_deep_fmap_matcher")}


def build_matcher(cfg: DictConfig, datamodule: ShapeDataModule, logger, output_dir: Path):
    """The configured matcher; trainable methods are trained first (:data:`TRAINERS`)."""
    name = str(cfg.method.name)
    if matcher_class(name).trainable:
        module, function = TRAINERS[name]
        return getattr(importlib.import_module(module), function)(cfg, datamodule, logger, output_dir)
    return get_matcher(name, **OmegaConf.to_container(cfg.method.params, resolve=True))


def registration_settings(cfg: DictConfig, method_cls: type) -> dict:
    """The settings a registration depends on: shape, method, and descriptor / model where used."""
    def plain(node):
        return OmegaConf.to_container(node, resolve=True)

    training = None
    if method_cls.trainable:  # every trainer setting but where it writes can change the trained network
        training = {"model": plain(cfg.get("model", {})),
                    "trainer": {k: v for k, v in plain(cfg.trainer).items() if k != "default_root_dir"}}
    return {"shape": plain(cfg.shape), "method": plain(cfg.method), "seed": int(cfg.seed),
            "descriptor": plain(cfg.descriptor) if method_cls.needs_descriptors else None, "training": training}


def run(cfg: DictConfig) -> float | None:
    """Run one configured job; returns ``cfg.optimized_metric`` for Hydra sweepers."""
    # everything that can be checked is checked before any work (dataset, phantom, shapes):
    # choices / ranges / types of the settings, method and structures, then files and folders
    validate_config(cfg)
    method_cls = matcher_class(str(cfg.method.name))
    structures = parse_structures(list(cfg.structure.structures))
    output_dir = preflight(cfg)
    pl.seed_everything(int(cfg.seed), workers=True)
    if cfg.get("torch_threads") is not None:
        import torch

        torch.set_num_threads(int(cfg.torch_threads))
    callbacks = [hydra.utils.instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None]
    dataset = build_dataset(cfg.data, n_jobs=int(cfg.n_jobs))
    # every subject's labels, once, before any meshing: one error lists every missing structure
    dataset.check_structures(structures, n_jobs=int(cfg.n_jobs))
    write_run_record(cfg, output_dir)
    datamodule = ShapeDataModule(
        dataset, structures, shape_params_from(cfg),
        DescriptorSpec(cfg.descriptor.name, OmegaConf.to_container(cfg.descriptor.params, resolve=True))
        if method_cls.needs_descriptors else None,
        cache_dir=cfg.paths.cache_dir, n_jobs=int(cfg.n_jobs), template=str(cfg.template),
        common_fov_margin_mm=cfg.shape.get("common_fov_margin_mm"))
    template_id = datamodule.choose_template()

    logger = hydra.utils.instantiate(cfg.logger) if cfg.get("logger") else None
    if logger is not None and hasattr(logger, "log_hyperparams"):   # the run's HParams row (resolved config keys)
        from kneefm.runs.tensorboard_logger import run_hparams

        logger.log_hyperparams(run_hparams(cfg, len(dataset.ids)))
    trainer_module = TRAINERS[method_cls.name][0] if method_cls.trainable else None
    key = registration_key(dataset, structures, template_id, registration_settings(cfg, method_cls),
                           correspondence_modules(method_cls, trainer_module))
    cache_file = Path(cfg.paths.cache_dir) / "registrations" / f"{key}.npz"
    cached = (load_registration(cache_file, structures, subject_splits(dataset), template_id)
              if cfg.get("reuse_registration", True) else None)
    if cached is not None:
        log.info("reusing the registration cached in %s", cache_file)
        metrics = reuse_registration(*cached, dataset, output_dir, logger, callbacks)
        _print_summary(cached[1])
    else:
        datamodule.setup("test")
        matcher = build_matcher(cfg, datamodule, logger, output_dir)
        if matcher is None:  # a non-zero rank of distributed training: rank 0 does the rest
            return None
        # mapping the template to every subject is one process on one device, whatever training used
        trainer = hydra.utils.instantiate(cfg.trainer, logger=logger or False, callbacks=callbacks,
                                          enable_checkpointing=False, devices=1, strategy="auto", num_nodes=1,
                                          max_steps=-1, fast_dev_run=False)
        module = CorrespondenceModule(matcher, cfg.method.name, output_dir, ground_truth_for(dataset),
                                      cache_file=cache_file, n_jobs=int(cfg.n_jobs))
        trainer.test(module, datamodule=datamodule, verbose=False)
        _print_summary(module.metrics)
        metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    value = metrics.get(cfg.get("optimized_metric", ""))
    return float(value) if value is not None else None


def reuse_registration(registered: RegisteredSet, metrics: dict, dataset, output_dir: Path, logger,
                       callbacks: list) -> dict[str, float]:
    """A cache hit: write the cached outputs into the run directory, log the correspondence
    metrics and run every :class:`RegistrationCallback` (the SSM stage) on the registration: no
    shapes are loaded and nothing is re-matched or re-scored. Returns every scalar logged."""
    registered.save(output_dir / "registered.npz")
    write_metrics(output_dir / "metrics.json", metrics)
    logged = scalar_metrics(metrics)
    if logger is not None:
        logger.log_metrics(logged, step=0)
    for callback in callbacks:
        if isinstance(callback, RegistrationCallback):
            logged.update(callback.run(registered, dataset, output_dir, logger))
        else:
            log.info("callback %s needs a trainer; skipped on a cached registration", type(callback).__name__)
    if logger is not None:
        logger.save()
    return logged


def _print_summary(metrics: dict) -> None:
    rows = [(s, v) for s, v in metrics.get("test", {}).items() if isinstance(v, dict)]
    for s, v in rows:
        parts = [f"{k}={v[k]:.3f}" for k in ("error_mean_mm", "error_median_mm", "error_p90_mm", "time_per_pair_s")
                 if k in v and np.isfinite(v[k])]
        log.info("%s %s: %s", metrics.get("method"), s, " ".join(parts) or "(no ground truth)")
