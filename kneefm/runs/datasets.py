"""Build a dataset (a :class:`~kneefm.data.folder.LabelMapFolder` of the configured layout) and its ground truth from a config."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Mapping

from kneefm.data.folder import LabelMapFolder
from kneefm.errors import KneeFMError

log = logging.getLogger(__name__)


def _plain(value):
    """A config node as plain Python (a ``DictConfig`` / ``ListConfig`` resolved; anything else as it is)."""
    from omegaconf import OmegaConf

    return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value


def _options(data_cfg: Mapping[str, Any], kind: str) -> dict[str, Any]:
    """The reader's keyword arguments from the ``data`` config (keys a layout does not use are left out,
    and ``labels`` / ``split_tibial_cartilage`` only where set, so that a layout keeps its own)."""
    from kneefm.data.sides import read_sides_csv

    sides_csv = data_cfg.get("knee_sides")
    options: dict[str, Any] = dict(
        test_fraction=float(data_cfg.get("test_fraction", 0.3)), seed=int(data_cfg.get("seed", 0)),
        knee_side=str(data_cfg.get("knee_side", "right")), max_subjects=data_cfg.get("max_subjects"),
        unknown_labels=str(data_cfg.get("unknown_labels", "warn")),
        knee_sides=read_sides_csv(sides_csv) if sides_csv else {},
        mirror_left=bool(data_cfg.get("mirror_left", False)), plausibility=_plain(data_cfg.get("plausibility")))
    if kind == "meshes":
        from kneefm.evaluation.voxelize import voxelize_structures

        options.update(voxel_mm=float(data_cfg.get("voxel_mm", 0.5)), voxelize=voxelize_structures)
        ignored = [k for k in ("labels", "split_tibial_cartilage") if data_cfg.get(k) is not None]
        if ignored:
            log.info("data.%s: not used for meshes (one file per structure)", ", data.".join(ignored))
        return options
    if data_cfg.get("labels") is not None:
        options["labels"] = {str(k): int(v) for k, v in data_cfg["labels"].items()}
    if data_cfg.get("split_tibial_cartilage") is not None:
        options["split_tibial_cartilage"] = int(data_cfg["split_tibial_cartilage"])
    return options


def build_dataset(data_cfg: Mapping[str, Any], n_jobs: int = 1) -> LabelMapFolder:
    """``data.kind``: ``phantom`` (generated on first use, then read as a folder), a layout of
    :data:`kneefm.data.layouts.LAYOUTS` (``folder``, ``nnunet``, ``oai_zib_mhd``, ``ski10``,
    ``meshes``), or ``auto`` (:func:`kneefm.data.layouts.detect_layout`).

    ``data.unknown_labels`` (``error`` | ``warn`` | ``ignore``, default ``warn``): what a label
    value outside ``data.labels`` does (:class:`~kneefm.data.folder.LabelMapFolder`); a run record
    written before the option existed reads as ``warn``. ``data.labels`` / ``data.split_tibial_cartilage``
    null: the layout's own (``dataset.json``'s names, the release's protocol). ``data.knee_sides``: a
    CSV of ``id,side``; ``data.mirror_left``: mirror left knees onto right ones (:mod:`kneefm.data.sides`).
    ``data.plausibility`` (``{volume_mm3: {S: [lo, hi] | null | false}, min_extent_voxels: n | null}``):
    the bounds of the structure checks (:class:`~kneefm.data.plausibility.Plausibility`), for every
    layout and the phantom; absent (a run record from before the option) or null: the defaults."""
    from kneefm.data.layouts import KINDS, LAYOUTS, detect_layout

    kind = data_cfg.get("kind", "folder")
    root = data_cfg.get("root")
    if root in (None, "???"):
        raise KneeFMError(f"data.root is not set: python train.py data={kind if kind in LAYOUTS else 'folder'} "
                          "data.root=/path/to/dataset")
    if kind not in KINDS:
        raise KneeFMError(f"unknown data.kind {kind!r}; expected one of {KINDS}")
    if kind == "phantom":
        from kneefm.data.phantom import PhantomConfig, generate_phantom

        cfg = PhantomConfig(n_subjects=int(data_cfg["n_subjects"]), seed=int(data_cfg["seed"]),
                            spacing=tuple(float(s) for s in data_cfg["spacing"]),
                            test_fraction=float(data_cfg["test_fraction"]),
                            pathology_fraction=float(data_cfg["pathology_fraction"]),
                            plate_variation=str(data_cfg.get("plate_variation", "narrow")),
                            autoseg_errors=str(data_cfg.get("autoseg_errors", "under")),
                            grid_rotation_deg=float(data_cfg.get("grid_rotation_deg", 0.0)), n_jobs=n_jobs)
        generate_phantom(root, cfg)
        kind = "folder"
    if not Path(root).exists():
        raise KneeFMError("dataset folder does not exist", path=str(root))
    if kind == "auto":
        kind = detect_layout(root)
        log.info("%s: read as data.kind=%s", root, kind)
    return LAYOUTS[kind](root=str(root), **_options(data_cfg, kind))


def ground_truth_for(dataset: LabelMapFolder):
    """The phantom's ground-truth correspondence, or ``None`` for real data."""
    from kneefm.data.phantom import PhantomGroundTruth

    return PhantomGroundTruth(dataset.root) if PhantomGroundTruth.is_phantom(dataset.root) else None
