"""LightningDataModule that prepares every subject's shapes (and descriptors) once, cached."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import pytorch_lightning as pl
from torch.utils.data import DataLoader

from kneefm.data.folder import LabelMapFolder
from kneefm.descriptors.store import DescriptorStore
from kneefm.correspondence.common_extent import cut_to_common_extent
from kneefm.geometry.pipeline import ShapeParams, prepare_shape_store
from kneefm.geometry.shape import Shape
from kneefm.geometry.shape_store import ShapeStore
from kneefm.runs.template import choose_template

log = logging.getLogger(__name__)


@dataclass
class DescriptorSpec:
    """Which per-vertex descriptor to compute (``None`` name = none needed)."""

    name: str | None = None
    params: dict = field(default_factory=dict)


class ShapeDataModule(pl.LightningDataModule):
    """All shapes of the chosen structures for every subject, the template, and descriptors.

    ``test_dataloader`` yields one subject id per batch: the correspondence run maps the
    template to each subject in turn.
    """

    def __init__(self, dataset: LabelMapFolder, structures: tuple[str, ...], shape_params: ShapeParams,
                 descriptor: DescriptorSpec | None = None, cache_dir: str | Path | None = None,
                 n_jobs: int = 1, template: str = "auto", common_fov_margin_mm: float | None = None):
        super().__init__()
        self.dataset = dataset
        self.structures = tuple(structures)
        self.shape_params = shape_params
        self.descriptor = descriptor or DescriptorSpec()
        self.cache_dir = cache_dir
        self.n_jobs = n_jobs
        self.requested_template = template
        self.common_fov_margin_mm = common_fov_margin_mm
        self.shapes: ShapeStore | dict[tuple[str, str], Shape] = {}
        # (subject, structure) -> (n, d) float32; read from the cache on demand (DescriptorStore)
        self.descriptors: DescriptorStore | dict = {}
        self.template_id: str | None = None

    def choose_template(self) -> str:
        """The template subject (chosen once; cheap: label-map features, cached)."""
        if self.template_id is None:
            self.template_id = choose_template(self.dataset, self.requested_template, self.cache_dir, self.n_jobs)
            log.info("template subject: %s", self.template_id)
        return self.template_id

    def setup(self, stage: str | None = None) -> None:
        if self.shapes:
            return
        self.choose_template()
        # read back from the cache on demand (ShapeStore): a cohort's shapes are GBs
        self.shapes = prepare_shape_store(self.dataset, self.dataset.ids, self.structures, self.shape_params,
                                          self.cache_dir, n_jobs=self.n_jobs)
        if self.common_fov_margin_mm is not None:   # every shape cut to what every image holds
            self.shapes = cut_to_common_extent(self.dataset, self.shapes, self.template_id,
                                               float(self.common_fov_margin_mm), self.shape_params.k,
                                               self.cache_dir, self.n_jobs)
        if self.descriptor.name:
            cache = Path(self.cache_dir) / "descriptors" if self.cache_dir else None
            self.descriptors = DescriptorStore.compute(self.shapes, self.descriptor.name, self.descriptor.params,
                                                       cache, self.n_jobs)

    @property
    def subject_ids(self) -> list[str]:
        return self.dataset.ids

    def test_dataloader(self) -> DataLoader:
        return DataLoader(self.subject_ids, batch_size=None, shuffle=False, collate_fn=lambda x: x)
