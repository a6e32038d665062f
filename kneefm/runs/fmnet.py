"""Train FMNet on ICP pseudo-ground-truth (or the phantom's true maps) and return its matcher.

Paper, Section 3: ``n_train_subjects`` (50) training subjects, ICP maps between every ordered
pair (one ICP per unordered pair gives both directions, each a separate training example); here
at most ``model.max_train_pairs`` ordered pairs (default 300, what 300 steps of batch 1 draw),
chosen by a seeded balanced rule (:func:`kneefm.correspondence.pseudo_gt.training_pairs`), ~1K
ground-truth-matched vertices per shape and iteration (``model.train_vertices``: the extractor
sees only those, as in the paper, or every vertex), lr 1e-3, 200-300 iterations. Validation
pairs use every vertex and map the template to held-out (test-split) subjects; where the
phantom's ground truth exists they also report ``val/error_mean_mm`` against it.
``model.supervision=gt`` trains on the true maps instead, to measure what pseudo-ground-truth
costs.

Caches (content-keyed, atomic): ICP pseudo-ground-truth maps and anchor geodesics.
"""

from __future__ import annotations

import gc
import logging
from pathlib import Path

import hydra
import numpy as np
import pytorch_lightning as pl
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import DataLoader

from kneefm.correspondence.pseudo_gt import icp_pseudo_ground_truth, training_pairs, true_maps
from kneefm.errors import KneeFMError
from kneefm.models.matcher import FMNetMatcher
from kneefm.models.pairs import PairDataset, PairSampler, collate_pairs, prepare_training_shapes
from kneefm.runs.datasets import ground_truth_for
from kneefm.runs.fmnet_module import FMNetModule, fmnet_config

log = logging.getLogger(__name__)


class PairDataModule(pl.LightningDataModule):
    """Training pairs (:func:`~kneefm.correspondence.pseudo_gt.training_pairs`) and validation pairs."""

    def __init__(self, train: PairDataset, val: PairDataset | None, batch_size: int = 1, seed: int = 0):
        super().__init__()
        self.train_set, self.val_set, self.batch_size, self.seed = train, val, int(batch_size), int(seed)

    def train_dataloader(self) -> DataLoader:
        trainer = self.trainer
        sampler = PairSampler(len(self.train_set.pairs), shuffle=True, seed=self.seed,
                              num_replicas=trainer.world_size if trainer else 1,
                              rank=trainer.global_rank if trainer else 0)
        return DataLoader(self.train_set, batch_size=self.batch_size, sampler=sampler, collate_fn=collate_pairs)

    def val_dataloader(self):
        if self.val_set is None:
            return []
        sampler = PairSampler(len(self.val_set.pairs), shuffle=False, seed=self.seed)
        return DataLoader(self.val_set, batch_size=1, sampler=sampler, collate_fn=collate_pairs)


def training_subjects(dataset, template_id: str, n: int, seed: int, structure: str) -> list[str]:
    """``n`` training-split subjects drawn with ``seed`` (sorted), the template always among them."""
    train_ids = dataset.split_ids("train")
    n_train = min(int(n), len(train_ids))
    if n_train < 2:
        raise KneeFMError(f"a learned method needs at least 2 training subjects, the dataset has {len(train_ids)}",
                          path=dataset.root, structure=structure)
    chosen = sorted(np.random.default_rng(int(seed)).choice(train_ids, n_train, replace=False).tolist())
    if template_id not in chosen:
        chosen[0] = template_id
    return chosen


def train_on_subset(cfg: DictConfig) -> bool:
    """``model.train_vertices``: ``sampled`` (the extractor sees only the sampled source vertices
    and target anchors, Litany's training), ``all`` (every vertex, exact projection) or ``auto``
    (sampled for per-vertex extractors, all for mesh GNNs, which need the whole graph)."""
    from kneefm.models.extractors import EXTRACTORS

    mode = str(cfg.model.get("train_vertices", "auto"))
    name = str(cfg.model.extractor.name)
    needs_edges = bool(getattr(EXTRACTORS.get(name), "needs_edges", False))
    if mode == "auto":
        return not needs_edges
    if mode not in ("sampled", "all"):
        raise KneeFMError(f"model.train_vertices must be 'auto', 'sampled' or 'all', got {mode!r}")
    if mode == "sampled" and needs_edges:
        raise KneeFMError(f"model.train_vertices=sampled needs a per-vertex extractor; {name!r} is a mesh GNN "
                          "that needs every vertex (use model.train_vertices=all)")
    return mode == "sampled"


def build_pair_data(cfg: DictConfig, shape_data, structure: str) -> tuple[PairDataModule, int]:
    """Prepared shapes, pseudo-ground-truth and the pair datasets for one structure."""
    mcfg = cfg.model
    ds = shape_data.dataset
    chosen = training_subjects(ds, shape_data.template_id, int(mcfg.n_train_subjects), int(cfg.seed), structure)
    n_train = len(chosen)
    val_ids = ds.split_ids("test")[: int(mcfg.n_val_pairs)]
    ids = chosen + val_ids
    cache = Path(cfg.paths.cache_dir)
    prepared = prepare_training_shapes([shape_data.shapes[(i, structure)] for i in ids],
                                       [shape_data.descriptors[(i, structure)] for i in ids],
                                       int(mcfg.n_anchors), int(cfg.seed), cache / "fmnet", int(cfg.n_jobs),
                                       label=f"anchor geodesics {structure}")
    shapes = [p.shape for p in prepared]
    train_pairs = training_pairs(n_train, mcfg.get("max_train_pairs"), int(cfg.seed))
    t = chosen.index(shape_data.template_id)
    val_pairs = [(t, n_train + v) for v in range(len(val_ids))]
    gt = ground_truth_for(ds)
    supervision = str(mcfg.supervision)
    if supervision == "icp":
        maps = icp_pseudo_ground_truth(shapes, train_pairs + val_pairs, cache, n_jobs=int(cfg.n_jobs))
    elif supervision == "gt":
        if gt is None:
            raise KneeFMError("model.supervision=gt needs ground-truth correspondences (the phantom)", path=ds.root)
        maps = true_maps(shapes, ids, train_pairs + val_pairs, gt)
    else:
        raise KneeFMError(f"model.supervision must be 'icp' or 'gt', got {supervision!r}")
    k = int(cfg.method.params.k)   # the map's basis, as the matcher maps with it
    train = PairDataset(prepared, {p: maps[p] for p in train_pairs}, n_samples=int(mcfg.n_samples), k=k,
                        seed=int(cfg.seed), pairs=train_pairs, vertex_subset=train_on_subset(cfg))
    val = None
    if val_pairs:
        val_true = true_maps(shapes, ids, val_pairs, gt) if gt is not None else None
        val = PairDataset(prepared, {p: maps[p] for p in val_pairs}, n_samples=int(mcfg.n_samples), k=k,
                          seed=int(cfg.seed), true_maps=val_true, pairs=val_pairs)
    in_dim = int(prepared[0].descriptor.shape[1])
    return PairDataModule(train, val, batch_size=int(mcfg.batch_size), seed=int(cfg.seed)), in_dim


def build_module(cfg: DictConfig, in_dim: int) -> FMNetModule:
    mcfg = cfg.model
    extractor_kwargs = OmegaConf.to_container(mcfg.extractor.kwargs, resolve=True) or {}
    extractor_kwargs["in_dim"] = in_dim
    net_kwargs = fmnet_config(str(mcfg.extractor.name), extractor_kwargs, str(mcfg.solver), float(mcfg.ridge),
                              str(mcfg.normalization))
    optimizer = hydra.utils.instantiate(mcfg.optimizer)
    scheduler = hydra.utils.instantiate(mcfg.scheduler) if mcfg.get("scheduler") else None
    # the network's configuration goes into every checkpoint: it reloads from the file alone
    return FMNetModule(net_kwargs=net_kwargs, optimizer=optimizer, scheduler=scheduler, eval_solver="procrustes",
                       k=int(cfg.method.params.k))


def train_fmnet_matcher(cfg: DictConfig, shape_data, logger, output_dir: Path) -> "StructureMatchers | None":
    """Train one FMNet per structure (as the paper) and return a matcher dispatching on structure.

    Returns ``None`` on the non-zero ranks of a distributed (DDP) run.
    """
    matchers = {}
    for structure in shape_data.structures:
        datamodule, in_dim = build_pair_data(cfg, shape_data, structure)
        module = build_module(cfg, in_dim)
        ckpt_dir = output_dir / "checkpoints" / structure
        callbacks = [pl.callbacks.ModelCheckpoint(dirpath=ckpt_dir, filename="best", monitor="val/loss",
                                                  mode="min", save_last=True),
                     pl.callbacks.LearningRateMonitor(logging_interval="step")]
        trainer = hydra.utils.instantiate(cfg.trainer, logger=logger or False, callbacks=callbacks,
                                          use_distributed_sampler=False)
        log.info("training FMNet for %s on %d pairs (%s supervision)", structure, len(datamodule.train_set.pairs),
                 cfg.model.supervision)
        trainer.fit(module, datamodule=datamodule, ckpt_path=cfg.model.get("ckpt_path"))
        if trainer.global_rank != 0:  # DDP: only rank 0 goes on to map the template to every subject
            return None
        best = callbacks[0].best_model_path
        if best and cfg.model.get("use_best", True):
            module = FMNetModule.load_from_checkpoint(best, weights_only=False)
        fm_params = OmegaConf.to_container(cfg.method.params, resolve=True)
        matchers[structure] = FMNetMatcher(module.net.cpu(), **fm_params)
        del trainer, module, datamodule, callbacks
        release_training_data()
    return StructureMatchers(matchers)


def release_training_data() -> None:
    """Free the finished structure's training data before the next structure's is built.

    A Lightning ``Trainer`` and its connectors reference each other, so a trainer that is no
    longer used (with its data module: the anchor geodesics, descriptors and pseudo-ground-truth of
    every training shape, ~0.9 GB per structure at 50 subjects) is freed only by a full garbage
    collection, which Python runs rarely once a run holds many long-lived objects: without this
    call a ``structure=all`` run kept all five structures' training data to its end (measured: the
    run's memory grew by 0.5-0.9 GB per structure at n = 30). Call it after dropping the names."""
    gc.collect()


class StructureMatchers:
    """One matcher per structure behind the single-matcher interface."""

    def __init__(self, matchers: dict):
        self.matchers = matchers

    def match(self, template, subject, template_desc=None, subject_desc=None):
        return self.matchers[template.structure].match(template, subject, template_desc, subject_desc)
