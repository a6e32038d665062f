"""``run(cfg)``: one correspondence (and, for learned methods, training) run from a Hydra config.

Steps: dataset (the phantom is generated on first use) -> shapes and descriptors (cached) ->
[train FMNet] -> template-to-subject maps through :class:`CorrespondenceModule` (outputs,
TensorBoard) -> callbacks (e.g. SSMs). A registration already computed with the same data,
method, template, shapes and seed is reused (``reuse_registration``), so sweeps over
downstream parameters do not recompute correspondences.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import numpy as np
import pytorch_lightning as pl
from omegaconf import DictConfig, OmegaConf

from kneefm.cache import content_hash, load_npz
from kneefm.geometry.meshing import MeshingParams
from kneefm.geometry.pipeline import ShapeParams, file_digest
from kneefm.runs.correspondence_module import CorrespondenceModule
from kneefm.runs.datasets import build_dataset, ground_truth_for
from kneefm.runs.shape_data import DescriptorSpec, ShapeDataModule
from kneefm.structures import parse_structures

log = logging.getLogger(__name__)


def shape_params_from(cfg: DictConfig) -> ShapeParams:
    return ShapeParams(meshing=MeshingParams(target_faces=int(cfg.shape.target_faces),
                                             smooth_sigma_mm=float(cfg.shape.smooth_sigma_mm)),
                       k=int(cfg.shape.k))


def build_matcher(cfg: DictConfig, datamodule: ShapeDataModule, logger, output_dir: Path):
    """The configured matcher; learned methods are trained first (see ``kneefm.runs.fmnet``)."""
    if cfg.method.get("trainable", False):
        from kneefm.runs.fmnet import train_fmnet_matcher

        return train_fmnet_matcher(cfg, datamodule, logger, output_dir)
    from kneefm.correspondence import get_matcher

    return get_matcher(cfg.method.name, **OmegaConf.to_container(cfg.method.params, resolve=True))


def code_fingerprint(*modules: str) -> str:
    """Hash of the source files of packages (a registration computed by other code is not reused)."""
    import importlib

    digests = []
    for name in modules:
        root = Path(importlib.import_module(name).__file__).parent
        digests += [(str(p.relative_to(root)), p.read_bytes()) for p in sorted(root.rglob("*.py"))]
    return content_hash(*[f"{n}:{len(b)}".encode() + b for n, b in digests])


def registration_key(cfg: DictConfig, datamodule: ShapeDataModule) -> str:
    """Content key of a registration: data files, structures, template, shapes, method, seed, code."""
    ds = datamodule.dataset
    digests = [file_digest(ds.subject(i).path) for i in ds.ids]
    return content_hash(digests, datamodule.structures, datamodule.template_id,
                        code_fingerprint("kneefm.correspondence", "kneefm.models", "kneefm.descriptors"),
                        OmegaConf.to_container(cfg.shape, resolve=True),
                        OmegaConf.to_container(cfg.method, resolve=True),
                        OmegaConf.to_container(cfg.descriptor, resolve=True) if cfg.method.get("uses_descriptors") else None,
                        OmegaConf.to_container(cfg.get("model", {}), resolve=True) if cfg.method.get("trainable") else None,
                        int(cfg.seed))


def run(cfg: DictConfig) -> float | None:
    """Run one configured job; returns ``cfg.optimized_metric`` for Hydra sweepers."""
    pl.seed_everything(int(cfg.seed), workers=True)
    if cfg.get("torch_threads") is not None:
        import torch

        torch.set_num_threads(int(cfg.torch_threads))
    output_dir = Path(cfg.paths.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    dataset = build_dataset(cfg.data, n_jobs=int(cfg.n_jobs))
    structures = parse_structures(list(cfg.structure.structures))
    needs_descriptors = bool(cfg.method.get("uses_descriptors", False))
    datamodule = ShapeDataModule(
        dataset, structures, shape_params_from(cfg),
        DescriptorSpec(cfg.descriptor.name, OmegaConf.to_container(cfg.descriptor.params, resolve=True))
        if needs_descriptors else None,
        cache_dir=cfg.paths.cache_dir, n_jobs=int(cfg.n_jobs), template=str(cfg.template))
    datamodule.setup("test")

    logger = hydra.utils.instantiate(cfg.logger) if cfg.get("logger") else None
    if logger is not None and hasattr(logger, "log_hyperparams"):
        logger.log_hyperparams({"method": cfg.method.name, "structure": cfg.structure.name,
                                "n_subjects": len(dataset.ids), "seed": int(cfg.seed)})
    cache_file = Path(cfg.paths.cache_dir) / "registrations" / f"{registration_key(cfg, datamodule)}.npz"
    cached = load_npz(cache_file) if cfg.get("reuse_registration", True) else None
    if cached is not None:
        log.info("reusing the registration cached in %s", cache_file)
        matcher = None
    else:
        matcher = build_matcher(cfg, datamodule, logger, output_dir)
        if matcher is None:  # a non-zero rank of distributed training: rank 0 does the rest
            return None

    callbacks = [hydra.utils.instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None]
    # mapping the template to every subject is one process on one device, whatever training used
    trainer = hydra.utils.instantiate(cfg.trainer, logger=logger or False, callbacks=callbacks,
                                      enable_checkpointing=False, devices=1, strategy="auto", num_nodes=1)
    module = CorrespondenceModule(matcher, cfg.method.name, output_dir, ground_truth_for(dataset), cached=cached,
                                  cache_file=cache_file, n_jobs=int(cfg.n_jobs))
    trainer.test(module, datamodule=datamodule, verbose=False)
    _print_summary(module.metrics)
    value = trainer.callback_metrics.get(cfg.get("optimized_metric", ""))
    return float(value) if value is not None else None


def _print_summary(metrics: dict) -> None:
    rows = [(s, v) for s, v in metrics.get("test", {}).items() if isinstance(v, dict)]
    for s, v in rows:
        parts = [f"{k}={v[k]:.3f}" for k in ("error_mean_mm", "error_median_mm", "error_p90_mm", "time_per_pair_s")
                 if k in v and np.isfinite(v[k])]
        log.info("%s %s: %s", metrics.get("method"), s, " ".join(parts) or "(no ground truth)")
