"""Train the deep functional map (``method=deep_fmap``, :mod:`kneefm.models.deep_fmap`) and return its matcher.

Per structure (one network each, as FMNet): ``model.n_train_subjects`` training subjects (the
template among them) are rigidly pre-aligned onto the template exactly as at test time, their
network inputs and DiffusionNet operators prepared once, and pairs drawn at random. The loss
(``model.loss``):

- ``unsupervised`` (default): ULRSSM's bijectivity + orthogonality + coupling of ``C`` with the
  soft point map of the features; needs no correspondences, so no ICP pairs are computed;
- ``soft_error``: the paper's soft error against ICP pseudo-ground-truth (one ICP per
  unordered pair, :mod:`kneefm.correspondence.pseudo_gt`), geodesics divided by the template's
  RMS radius (dimensionless, so that ``both`` adds terms of similar size); at most
  ``model.max_train_pairs`` ordered pairs (seeded, balanced:
  :func:`~kneefm.correspondence.pseudo_gt.training_pairs`), and the steps draw from those;
- ``both``: their sum, the soft error weighted by ``model.soft_error_weight``.

Partial overlap (``model.partial_area_ratio``, off by default): pairs whose smaller surface has
less than that fraction of the larger one's area train with the partial-map terms
(:func:`kneefm.models.deep_fmap.unsupervised_pair_loss`), as do test-time adaptation steps.

Augmentation: the extrinsic inputs (xyz, normals) of each training shape are rotated by a random
rotation of at most ``model.augment_rotation_deg`` about the template centroid at every step.
Validation (every ``trainer.val_check_interval`` steps): the unsupervised loss of template ->
held-out subject pairs (``val/loss``, label-free, used to keep the best checkpoint) and, on the
phantom, ``val/error_mean_mm`` of the features' nearest-neighbour map against the ground truth.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import numpy as np
import pytorch_lightning as pl
import torch
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import DataLoader, Dataset

from kneefm.correspondence.matchers import ProcrustesMatcher
from kneefm.correspondence.pseudo_gt import icp_pseudo_ground_truth, training_pairs
from kneefm.errors import KneeFMError
from kneefm.linalg import random_rotation
from kneefm.models.deep_fmap import (DEFAULT_PRIOR, INPUT_WIDTHS, DeepFMapMatcher, DeepFMapNet, DeepShape,
                                     TemplateFrame, check_inputs, diffusion_operators_of, feature_pointmap,
                                     input_width, invert_rigid, shape_inputs, unsupervised_pair_loss)
from kneefm.models.losses import soft_correspondence, soft_error_loss
from kneefm.models.pairs import anchor_geodesics
from kneefm.models.unsupervised_losses import UnsupervisedFMapLoss
from kneefm.parallel import parallel_map
from kneefm.progress import progress
from kneefm.runs.datasets import ground_truth_for
from kneefm.runs.fmnet import StructureMatchers, release_training_data, training_subjects

log = logging.getLogger(__name__)
LOSSES = ("unsupervised", "soft_error", "both")
MATCHER_CONFIG_KEY = "kneefm_deep_fmap_matcher"


def rotate_inputs(inputs: torch.Tensor, names, R: np.ndarray) -> torch.Tensor:
    """The inputs with their ``xyz`` and ``normals`` blocks rotated by ``R`` (about the template centroid)."""
    out, col = inputs.clone(), 0
    Rt = torch.as_tensor(R.T, dtype=inputs.dtype)
    for name in names:
        width = INPUT_WIDTHS[name]
        if name in ("xyz", "normals"):
            out[:, col:col + 3] = inputs[:, col:col + 3] @ Rt
        col += width
    return out


class _Pairs(Dataset):
    """Step ``i`` -> a pair of training-shape indices, reproducible from the seed: any two different
    shapes, or a row of ``pairs`` ((p, 2), the capped pseudo-ground-truth pairs) when given."""

    def __init__(self, n_shapes: int, n_steps: int, seed: int, pairs=None):
        rng = np.random.default_rng(seed)
        if pairs is not None:
            self.pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)[rng.integers(len(pairs), size=n_steps)]
            return
        first = rng.integers(n_shapes, size=n_steps)
        second = (first + rng.integers(1, n_shapes, size=n_steps)) % n_shapes   # never the same shape
        self.pairs = np.stack([first, second], 1)

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, i: int):
        return tuple(int(v) for v in self.pairs[i])


class DeepFMapModule(pl.LightningModule):
    """Lightning training of :class:`DeepFMapNet` on prepared shapes (module docstring)."""

    def __init__(self, net: DeepFMapNet, train_shapes: list[DeepShape], val_shapes: list[DeepShape],
                 inputs, loss: UnsupervisedFMapLoss, mode: str = "unsupervised", lr: float = 1e-3,
                 augment_deg: float = 10.0, seed: int = 0, val_truth: list[np.ndarray] | None = None,
                 soft_error: dict | None = None, partial_area_ratio: float | None = None,
                 coupling_samples: int | None = None, matcher_config: dict | None = None):
        super().__init__()
        if mode not in LOSSES:
            raise KneeFMError(f"model.loss must be one of {LOSSES}, got {mode!r}")
        self.net, self.loss, self.mode, self.lr = net, loss, mode, float(lr)
        self.train_shapes, self.val_shapes, self.inputs = train_shapes, val_shapes, check_inputs(inputs)
        self.augment_deg, self.rng = float(augment_deg), np.random.default_rng(seed)
        self.val_truth, self.soft, self.partial = val_truth, soft_error, partial_area_ratio
        self.coupling_samples = coupling_samples
        self.matcher_config = matcher_config

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        """Every checkpoint carries what :func:`load_deep_fmap_matcher` needs to rebuild the matcher."""
        if self.matcher_config is not None:
            checkpoint[MATCHER_CONFIG_KEY] = self.matcher_config

    def _augmented(self, shape: DeepShape) -> DeepShape:
        if self.augment_deg <= 0:
            return shape
        R = random_rotation(self.rng, self.augment_deg)
        return DeepShape(shape.shape, rotate_inputs(shape.inputs, self.inputs, R), shape.ops, shape.spectrum)

    def _soft_error(self, i: int, j: int, C_xy: torch.Tensor) -> torch.Tensor:
        """Soft error of ``C_xy`` on ``n_samples`` random source vertices against the pseudo-GT map."""
        s = self.soft
        samples = self.rng.choice(self.train_shapes[i].shape.n_verts, s["n_samples"], replace=False)
        targets = s["maps"][(i, j)][samples]
        anchors = s["anchors"][j]
        geodesics = torch.as_tensor(s["geodesics"][j][:, targets] / s["scale"])[None]
        P = soft_correspondence(C_xy, self.train_shapes[i].spectrum["evecs"][samples][None],
                                self.train_shapes[j].spectrum["evecs"][anchors][None])
        return soft_error_loss(P, geodesics)

    def training_step(self, batch, batch_idx: int) -> torch.Tensor:
        i, j = (int(v) for v in batch)
        x, y = self._augmented(self.train_shapes[i]), self._augmented(self.train_shapes[j])
        terms, C_xy, _ = unsupervised_pair_loss(self.net, self.loss, x, y, self.partial, self.coupling_samples,
                                                self.rng)
        total = terms["total"] if self.mode != "soft_error" else 0.0 * terms["total"]
        if self.mode in ("soft_error", "both"):
            terms["soft_error"] = self._soft_error(i, j, C_xy)
            total = total + self.soft["weight"] * terms["soft_error"]
        for name, value in terms.items():
            if name != "total":
                self.log(f"train/{name}", value, batch_size=1)
        self.log("train/loss", total, prog_bar=True, batch_size=1)
        return total

    def validation_step(self, batch, batch_idx: int) -> None:
        template, subject = self.train_shapes[0], self.val_shapes[int(batch)]
        terms, _, _ = unsupervised_pair_loss(self.net, self.loss, template, subject, self.partial,
                                             self.coupling_samples, np.random.default_rng(int(batch)))
        self.log("val/loss", terms["total"], prog_bar=True, batch_size=1)
        if self.val_truth is not None:
            t2s = feature_pointmap(self.net.features(template), self.net.features(subject))
            err = np.linalg.norm(subject.shape.verts[t2s] - self.val_truth[int(batch)], axis=1).mean()
            self.log("val/error_mean_mm", float(err), prog_bar=True, batch_size=1)

    def configure_callbacks(self):
        """Start, progress (rate, time left) and end lines of the training."""
        from kneefm.runs.training_progress import TrainingProgress

        return [TrainingProgress("training deep_fmap")]

    def configure_optimizers(self):
        return torch.optim.Adam(self.net.parameters(), lr=self.lr)


def _deep_parts(template, shape, frame, inputs, params, k_eig, shot):
    """Network inputs and DiffusionNet operators of one shape (numpy: a task for worker processes).

    The pre-alignment is the matcher's own (:meth:`FunctionalMapMatcher.rigid_transform` with the
    method's parameters), so training sees shapes placed exactly as they are at test time."""
    aligner = ProcrustesMatcher(**{"orientation_prior": DEFAULT_PRIOR, **params})
    to_template = np.eye(4) if shape is template else invert_rigid(aligner.rigid_transform(template, shape))
    return shape_inputs(shape, to_template, frame, inputs, shot), diffusion_operators_of(shape, k_eig)


def prepare_deep_shapes(template, shapes: list, frame: TemplateFrame, inputs, params: dict, k: int, k_eig: int,
                        shots: list | None, n_jobs: int, label: str) -> list[DeepShape]:
    """:class:`DeepShape` of every shape, pre-aligned onto ``template`` (in parallel)."""
    tasks = ((template, s, frame, inputs, params, k_eig, None if shots is None else shots[n])
             for n, s in enumerate(shapes))
    parts = progress(parallel_map(_deep_parts, tasks, n_jobs), label, total=len(shapes))
    return [DeepShape.from_parts(s, x, ops, k) for s, (x, ops) in zip(shapes, parts)]


def _soft_error_data(cfg: DictConfig, shapes: list, frame: TemplateFrame) -> dict:
    """Pseudo-ground-truth maps between the training pairs (at most ``model.max_train_pairs``) and
    anchor geodesics (both cached, the geodesics shared with FMNet's), for ``soft_error``;
    ``pairs``: the capped pairs the steps draw from (``None``: every ordered pair, as before)."""
    mcfg = cfg.model
    n = len(shapes)
    pairs = training_pairs(n, mcfg.get("max_train_pairs"), int(cfg.seed))
    maps = icp_pseudo_ground_truth(shapes, pairs, Path(cfg.paths.cache_dir), n_jobs=int(cfg.n_jobs))
    cache = Path(cfg.paths.cache_dir) / "fmnet"
    tasks = ((s, int(mcfg.n_anchors), int(cfg.seed), cache) for s in shapes)
    prepared = parallel_map(anchor_geodesics, tasks, int(cfg.n_jobs))
    anchors, geodesics = (list(x) for x in zip(*prepared))
    return {"maps": maps, "pairs": pairs if len(pairs) < n * (n - 1) else None,
            "anchors": anchors, "geodesics": geodesics, "scale": frame.scale,
            "n_samples": int(mcfg.n_samples), "weight": float(mcfg.soft_error_weight)}


def _optional(mcfg: DictConfig, key: str, cast):
    """``cast(mcfg[key])``, or None when the key is null or absent."""
    value = mcfg.get(key)
    return None if value is None else cast(value)


def matcher_config(net: DeepFMapNet, inputs, frame: TemplateFrame, k_eig: int, pointmap: str, tta_steps: int,
                   tta_lr: float, loss_kwargs: dict, partial_area_ratio: float | None,
                   coupling_samples: int | None, fm_params: dict, feature_weight: float = 0.0,
                   feature_dims: int | None = None) -> dict:
    """Plain-value description of a :class:`DeepFMapMatcher` (what a checkpoint stores)."""
    return {"net": dict(net.config), "inputs": list(inputs),
            "frame": {"centre": [float(c) for c in frame.centre], "scale": float(frame.scale)},
            "k_eig": int(k_eig), "pointmap": str(pointmap), "tta_steps": int(tta_steps), "tta_lr": float(tta_lr),
            "loss": dict(loss_kwargs), "partial_area_ratio": partial_area_ratio,
            "coupling_samples": coupling_samples, "feature_weight": float(feature_weight),
            "feature_dims": None if feature_dims is None else int(feature_dims),
            "fm_params": dict(fm_params)}


def _fm_params_of(config: dict) -> dict:
    """A checkpoint's functional-map parameters; checkpoints from before the deformation fit had
    a data term choice were fitted point-to-point."""
    params = dict(config["fm_params"])
    if params.get("deform_basis") is not None:
        params.setdefault("deform_data_term", "point")
    return params


def matcher_from_config(net: DeepFMapNet, config: dict, shot_fn=None) -> DeepFMapMatcher:
    """The :class:`DeepFMapMatcher` described by :func:`matcher_config` around a (trained) ``net``.

    ``shot_fn`` (``Shape -> (n, 352)``) defaults to an uncached SHOT when ``"shot"`` is an input."""
    if shot_fn is None and "shot" in config["inputs"]:
        from kneefm.descriptors import compute_descriptor

        def shot_fn(shape):
            return compute_descriptor("shot", shape)
    frame = TemplateFrame(np.asarray(config["frame"]["centre"], dtype=np.float64), float(config["frame"]["scale"]))
    return DeepFMapMatcher(net.cpu(), config["inputs"], frame, k_eig=config["k_eig"], shot_fn=shot_fn,
                           pointmap=config["pointmap"], tta_steps=config["tta_steps"], tta_lr=config["tta_lr"],
                           loss=UnsupervisedFMapLoss(**config["loss"]),
                           partial_area_ratio=config["partial_area_ratio"],
                           coupling_samples=config["coupling_samples"],
                           feature_weight=config.get("feature_weight", 0.0),  # absent before it existed
                           feature_dims=config.get("feature_dims"),           # absent before it existed
                           **_fm_params_of(config))


def load_deep_fmap_matcher(path: str | Path, shot_fn=None) -> DeepFMapMatcher:
    """A trained ``deep_fmap`` matcher from its checkpoint file alone (``checkpoints/<S>/best.ckpt``).

    Example: ``load_deep_fmap_matcher(run / "checkpoints/FC/best.ckpt").match(template, subject)``.
    """
    path = Path(path)
    if not path.is_file():
        raise KneeFMError("checkpoint file not found", path=str(path))
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a truncated or foreign file: say which
        raise KneeFMError(f"cannot read the checkpoint ({type(exc).__name__}: {exc})", path=str(path)) from exc
    config = checkpoint.get(MATCHER_CONFIG_KEY) if isinstance(checkpoint, dict) else None
    if config is None:
        raise KneeFMError(f"not a deep_fmap checkpoint of this kneefm version (no {MATCHER_CONFIG_KEY!r} entry; "
                          "checkpoints written before it was added cannot be reloaded alone)", path=str(path))
    net = DeepFMapNet(**config["net"])
    state = {k[len("net."):]: v for k, v in checkpoint["state_dict"].items() if k.startswith("net.")}
    net.load_state_dict(state)
    return matcher_from_config(net, config, shot_fn)


def train_deep_fmap_matcher(cfg: DictConfig, shape_data, logger, output_dir: Path) -> StructureMatchers:
    """Train one :class:`DeepFMapNet` per structure and return a matcher dispatching on structure."""
    from kneefm.descriptors import compute_descriptor

    mcfg = cfg.model
    inputs = check_inputs(list(mcfg.inputs))
    params = OmegaConf.to_container(cfg.method.params, resolve=True)
    k, k_eig = int(params.get("k", cfg.shape.k)), int(mcfg.k_eig)
    cache = Path(cfg.paths.cache_dir) / "descriptors"

    def shot_fn(shape):
        return compute_descriptor("shot", shape, cache_dir=cache)

    loss_kwargs = OmegaConf.to_container(mcfg.unsupervised, resolve=True)
    loss = UnsupervisedFMapLoss(**loss_kwargs)
    gt = ground_truth_for(shape_data.dataset)
    matchers = {}
    for structure in shape_data.structures:
        ds, template_id = shape_data.dataset, shape_data.template_id
        train_ids = training_subjects(ds, template_id, int(mcfg.n_train_subjects), int(cfg.seed), structure)
        train_ids = [template_id] + [i for i in train_ids if i != template_id]     # template first
        val_ids = ds.split_ids("test")[: int(mcfg.n_val_pairs)]
        template = shape_data.shapes[(template_id, structure)]
        frame = TemplateFrame.of(template)
        shapes = [shape_data.shapes[(i, structure)] for i in train_ids + val_ids]
        shots = [shot_fn(s) for s in shapes] if "shot" in inputs else None
        deep = prepare_deep_shapes(template, shapes, frame, inputs, params, k, k_eig, shots, int(cfg.n_jobs),
                                   f"deep_fmap inputs {structure}")
        train_shapes, val_shapes = deep[:len(train_ids)], deep[len(train_ids):]
        val_truth = None
        if gt is not None and val_ids:
            val_truth = [gt.map_points(template.verts, template_id, v) for v in val_ids]
        soft = _soft_error_data(cfg, shapes[:len(train_ids)], frame) if mcfg.loss in ("soft_error", "both") else None
        net = DeepFMapNet(input_width(inputs), **OmegaConf.to_container(mcfg.net, resolve=True))
        partial = _optional(mcfg, "partial_area_ratio", float)
        samples = _optional(mcfg, "coupling_samples", int)
        feature_dims = _optional(mcfg, "feature_dims", int)
        config = matcher_config(net, inputs, frame, k_eig, str(mcfg.pointmap), int(mcfg.tta_steps),
                                float(mcfg.tta_lr), loss_kwargs, partial, samples, params,
                                float(mcfg.get("feature_weight", 0.0)), feature_dims)
        module = DeepFMapModule(net, train_shapes, val_shapes, inputs, loss, str(mcfg.loss), float(mcfg.lr),
                                float(mcfg.augment_rotation_deg), int(cfg.seed), val_truth, soft, partial, samples,
                                matcher_config=config)
        ckpt_dir = output_dir / "checkpoints" / structure
        callbacks = [pl.callbacks.ModelCheckpoint(dirpath=ckpt_dir, filename="best", monitor="val/loss", mode="min",
                                                  save_last=True)] if val_ids else []
        trainer = hydra.utils.instantiate(cfg.trainer, logger=logger or False, callbacks=callbacks,
                                          limit_val_batches=len(val_ids) if val_ids else 0,
                                          num_sanity_val_steps=0)
        n_steps = int(cfg.trainer.max_steps) if int(cfg.trainer.max_steps) > 0 else 1000
        train_loader = DataLoader(_Pairs(len(train_shapes), n_steps, int(cfg.seed),
                                         None if soft is None else soft["pairs"]),
                                  batch_size=None, shuffle=False)
        val_loader = DataLoader(list(range(len(val_ids))), batch_size=None) if val_ids else None
        log.info("training deep_fmap for %s on %d shapes (%s loss, inputs %s)", structure, len(train_shapes),
                 mcfg.loss, ",".join(inputs))
        trainer.fit(module, train_dataloaders=train_loader, val_dataloaders=val_loader,
                    ckpt_path=mcfg.get("ckpt_path"))
        best = callbacks[0].best_model_path if callbacks else ""
        if best and mcfg.get("use_best", True):
            state = torch.load(best, map_location="cpu", weights_only=False)["state_dict"]
            module.load_state_dict(state)
        matchers[structure] = matcher_from_config(module.net, config, shot_fn)
        del trainer, module, callbacks, train_shapes, val_shapes, deep, soft, shots
        release_training_data()
    return StructureMatchers(matchers)
