"""The config a run is given, checked as the run starts, before any work.

Two layers, both raising :class:`KneeFMError` naming the key, the value and what is allowed:

- types of the ``ssm`` group (:class:`SSMConfig`): :func:`validate_ssm` merges the composed
  ``ssm`` node into a structured schema, so an unknown key (``ssm.fit.reg_wieght=1``) or a value
  of the wrong type (``ssm.variance=high``) fails whatever launcher composed the config (a schema
  in Hydra's ConfigStore would have to be registered again in every launcher's worker process);
- choices and ranges of every option that has them: one table per part of the config
  (:data:`SSM_OPTIONS`, :data:`RUN_OPTIONS`), key -> rule (:class:`OneOf`, :class:`Number`,
  :class:`NonEmpty`, :class:`Checked`). A key is a dotted path; ``*`` stands for every item of a
  list or mapping (``models.*.method``). Keys absent from the config (a method without that parameter, a data
  kind without that key) are not checked. ``ssm.variance=2`` gives
  ``ssm.variance=2 is out of range: expected a number in (0, 1]``.

:func:`validate_config` (``train.py``) checks the whole run config; :func:`validate_ssm` (also
``eval.py``) the ``ssm`` group. The meaning of every value is in the yaml files under ``conf/``;
the sets of choices come from the code that consumes them where it names them (registries such
as ``REFINEMENTS`` or ``EXTRACTORS``, imported only when a key that needs them is checked).
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Mapping, Optional, Sequence

from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from kneefm.errors import KneeFMError


# ---------------------------------------------------------------------------------- ssm types
@dataclass
class ModelEntry:
    method: str = MISSING
    scheme: str = MISSING


@dataclass
class FitConfig:
    reg_weight: float = MISSING
    form: str = MISSING


@dataclass
class SpecificityConfig:
    n_samples: int = MISSING
    distribution: str = MISSING
    n_modes: list[int] = MISSING
    seed: int = MISSING
    candidates: Optional[int] = MISSING


@dataclass
class FiguresConfig:
    enabled: bool = MISSING
    n_modes: int = MISSING
    sds: list[float] = MISSING
    max_points: int = MISSING


@dataclass
class ApplicationsConfig:
    reg_weight: float = MISSING


@dataclass
class ExportsConfig:
    enabled: bool = MISSING
    n_modes: int = MISSING
    sds: list[float] = MISSING
    subjects: bool = MISSING


@dataclass
class SSMConfig:
    models: list[ModelEntry] = MISSING
    variance: float = MISSING
    n_modes: Optional[int] = MISSING
    gpa_scaling: bool = MISSING
    cca_variance: float = MISSING
    cca_reg: float = MISSING
    rpca: dict[str, Any] = MISSING
    distance: str = MISSING
    fit: FitConfig = MISSING
    applications: ApplicationsConfig = MISSING
    specificity: SpecificityConfig = MISSING
    dice: bool = MISSING
    dice_max_subjects: Optional[int] = MISSING
    figures: FiguresConfig = MISSING
    save_models: bool = MISSING
    exports: ExportsConfig = MISSING


# ---------------------------------------------------------------------------------- rules
def _shown(value) -> str:
    """A config value as the user writes it on the command line (``null``, ``true``, ``[a, b]``)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_shown(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_shown(v)}" for k, v in value.items()) + "}"
    return str(value)


def _registry(module: str, name: str) -> Callable[[], tuple]:
    """The names in ``module.name`` (a tuple, or a registry dict's keys), imported only when a key
    that needs them is checked (so that ``eval.py`` never imports the networks' modules)."""
    def names() -> tuple:
        return tuple(getattr(importlib.import_module(module), name))
    return names


@dataclass(frozen=True)
class OneOf:
    """A value from a fixed set: ``choices`` (a tuple, or a function returning one, for a
    registry), compared with their type (``1`` is no ``true``); ``nullable`` also allows null."""

    choices: tuple | Callable[[], tuple]
    nullable: bool = False

    def allowed(self) -> tuple:
        return self.choices() if callable(self.choices) else self.choices

    def problem(self, value) -> str | None:
        if value is None and self.nullable:
            return None
        if any(type(value) is type(c) and value == c for c in self.allowed()):
            return None
        return "is not one of the choices"

    def expected(self) -> str:
        return "one of " + " | ".join(_shown(c) for c in self.allowed()) + (", or null" if self.nullable else "")


@dataclass(frozen=True)
class Number:
    """A number (``integer``: a whole one) between ``low`` and ``high`` (``None``: unbounded),
    the bounds included unless ``open_low`` / ``open_high``; ``nullable`` also allows null."""

    low: float | None = None
    high: float | None = None
    open_low: bool = False
    open_high: bool = False
    integer: bool = False
    nullable: bool = False

    def problem(self, value) -> str | None:
        if value is None and self.nullable:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
            return "is not an integer" if self.integer else "is not a number"
        if self.integer and not float(value).is_integer():
            return "is not an integer"
        below = self.low is not None and (value <= self.low if self.open_low else value < self.low)
        above = self.high is not None and (value >= self.high if self.open_high else value > self.high)
        return "is out of range" if below or above else None

    def expected(self) -> str:
        kind = "an integer" if self.integer else "a number"
        low, high = (None if b is None else _shown(int(b) if float(b).is_integer() else b)
                     for b in (self.low, self.high))
        if low is not None and high is not None:
            text = f"{kind} in {'(' if self.open_low else '['}{low}, {high}{')' if self.open_high else ']'}"
        elif low is not None:
            text = f"{kind} {'>' if self.open_low else '>='} {low}"
        elif high is not None:
            text = f"{kind} {'<' if self.open_high else '<='} {high}"
        else:
            text = kind
        return text + (", or null" if self.nullable else "")


@dataclass(frozen=True)
class NonEmpty:
    """A list with at least one item (the items have rules of their own, under ``key.*``)."""

    def problem(self, value) -> str | None:
        if not isinstance(value, (list, tuple)):
            return "is not a list"
        return None if value else "is empty"

    def expected(self) -> str:
        return "a non-empty list"


@dataclass(frozen=True)
class Workers:
    """A worker count as joblib reads it: ``n >= 1`` workers, or ``-1`` (one per core), ``-2`` (all
    but one), ...; ``0`` means nothing."""

    def problem(self, value) -> str | None:
        if isinstance(value, bool) or not isinstance(value, int):
            return "is not an integer"
        return "is out of range" if value == 0 else None

    def expected(self) -> str:
        return "a worker count >= 1, or -1 for one per core (-2: all but one, ...)"


@dataclass(frozen=True)
class Checked:
    """A value checked by the code that consumes it: ``module.problem`` (value -> why it is
    wrong, or ``None``) and ``module.expected`` (the text of what is allowed), imported only when
    the key is checked (as :func:`_registry`), so that the rule and the reader's own check of the
    value (e.g. :meth:`kneefm.data.plausibility.Plausibility.from_config`) cannot disagree."""

    module: str
    problem_name: str
    expected_name: str

    def problem(self, value) -> str | None:
        return getattr(importlib.import_module(self.module), self.problem_name)(value)

    def expected(self) -> str:
        return getattr(importlib.import_module(self.module), self.expected_name)


FLAG = OneOf((True, False))
FRACTION = Number(0, 1)                                   # [0, 1]
PART = Number(0, 1, open_low=True)                        # (0, 1]
SHARE = Number(0, 1, open_high=True)                      # [0, 1)
NON_NEGATIVE = Number(low=0)
POSITIVE = Number(low=0, open_low=True)
COUNT = Number(low=1, integer=True)                       # 1, 2, ...
COUNT_OR_NULL = Number(low=1, integer=True, nullable=True)
NON_NEGATIVE_COUNT = Number(low=0, integer=True)          # 0, 1, ...
INTEGER = Number(integer=True)
ANGLE_DEG = Number(0, 180)

# ---------------------------------------------------------------------------------- tables
#: the ``ssm`` group (conf/ssm/default.yaml; consumed by kneefm.analysis.SSMParams)
SSM_OPTIONS: dict[str, Any] = {
    "models": NonEmpty(),
    "models.*.method": OneOf(_registry("kneefm.analysis.params", "METHODS")),
    "models.*.scheme": OneOf(_registry("kneefm.ssm.weights", "SCHEMES")),
    "variance": PART,
    "n_modes": COUNT_OR_NULL,
    "cca_variance": PART,
    "cca_reg": FRACTION,
    "rpca.lam": Number(low=0, open_low=True, nullable=True),
    "rpca.tol": POSITIVE,
    "rpca.max_iter": COUNT,
    "distance": OneOf(_registry("kneefm.ssm.metrics", "DISTANCES")),
    "fit.reg_weight": NON_NEGATIVE,
    "fit.form": OneOf(_registry("kneefm.ssm.fitting", "FORMS")),
    "applications.reg_weight": NON_NEGATIVE,
    "specificity.n_samples": NON_NEGATIVE_COUNT,
    "specificity.distribution": OneOf(_registry("kneefm.analysis.params", "SPEC_DISTRIBUTIONS")),
    "specificity.n_modes.*": COUNT,
    "specificity.seed": INTEGER,
    "specificity.candidates": COUNT_OR_NULL,
    "dice_max_subjects": Number(low=0, integer=True, nullable=True),
    "figures.n_modes": COUNT,
    "figures.sds": NonEmpty(),
    "figures.sds.*": Number(),
    "figures.max_points": Number(low=10, integer=True),
    "exports.n_modes": NON_NEGATIVE_COUNT,
    "exports.sds": NonEmpty(),
    "exports.sds.*": POSITIVE,
}

#: everything else a train.py run reads (conf/train.yaml, conf/data, conf/method, conf/model, ...)
RUN_OPTIONS: dict[str, Any] = {
    # train.yaml
    "seed": INTEGER,
    "n_jobs": Workers(),
    "torch_threads": COUNT_OR_NULL,
    "reuse_registration": FLAG,
    "parallel.backend": OneOf(_registry("kneefm.parallel", "BACKENDS")),   # parallel.address: checked on connecting
    "shape.target_faces": COUNT,
    "shape.smooth_sigma_mm": NON_NEGATIVE,
    "shape.bone_grid_mm": Number(low=0, open_low=True, nullable=True),
    "shape.common_fov_margin_mm": Number(low=0, nullable=True),
    "shape.k": COUNT,
    # conf/data (kneefm.runs.datasets.build_dataset, kneefm.data.folder, the phantom)
    "data.kind": OneOf(_registry("kneefm.data.layouts", "KINDS")),
    "data.knee_side": OneOf(("right", "left")),
    "data.mirror_left": FLAG,
    "data.voxel_mm": POSITIVE,
    "data.unknown_labels": OneOf(_registry("kneefm.data.folder", "UNKNOWN_LABEL_POLICIES")),
    # data.plausibility (kneefm.data.plausibility.Plausibility.from_config): the node's keys, then its values
    "data.plausibility": Checked("kneefm.data.plausibility", "spec_problem", "SPEC_EXPECTED"),
    "data.plausibility.volume_mm3": Checked("kneefm.data.plausibility", "volumes_problem", "VOLUMES_EXPECTED"),
    "data.plausibility.volume_mm3.*": Checked("kneefm.data.plausibility", "volume_range_problem",
                                              "VOLUME_RANGE_EXPECTED"),
    "data.plausibility.min_extent_voxels": Checked("kneefm.data.plausibility", "min_extent_problem",
                                                   "MIN_EXTENT_EXPECTED"),
    "data.labels.*": COUNT,                                 # 0 is the background
    "data.test_fraction": SHARE,
    "data.seed": INTEGER,
    "data.split_tibial_cartilage": COUNT_OR_NULL,
    "data.max_subjects": COUNT_OR_NULL,
    "data.n_subjects": Number(low=2, integer=True),         # a template and at least one subject
    "data.spacing.*": POSITIVE,
    "data.pathology_fraction": SHARE,
    "data.grid_rotation_deg": Number(0, 45),
    "data.plate_variation": OneOf(_registry("kneefm.data.phantom.plates", "PLATE_VARIATIONS")),
    "data.autoseg_errors": OneOf(_registry("kneefm.data.phantom.autoseg_model", "AUTOSEG_PRESETS")),
    # conf/descriptor
    "descriptor.params.radius_rel": POSITIVE,
    # conf/method/*.yaml params (kneefm.correspondence.matchers, kneefm.correspondence.icp)
    "method.params.k": COUNT,
    "method.params.refine": OneOf(_registry("kneefm.correspondence.refine", "REFINEMENTS")),
    "method.params.refine_iters": NON_NEGATIVE_COUNT,
    "method.params.refine_samples": COUNT_OR_NULL,
    "method.params.zoomout_k_max": COUNT_OR_NULL,
    "method.params.zoomout_k_start": COUNT_OR_NULL,
    "method.params.zoomout_step": COUNT,
    "method.params.deform_basis": COUNT_OR_NULL,
    "method.params.deform_iters": NON_NEGATIVE_COUNT,
    "method.params.deform_samples": COUNT_OR_NULL,
    "method.params.deform_data_term": OneOf(_registry("kneefm.correspondence.deformation_fit", "DATA_TERMS")),
    **{f"method.params.{w}": NON_NEGATIVE for w in ("deform_normal_weight", "deform_tol", "deform_map_weight")},
    "method.params.orientation_prior": OneOf(("channels", "select", "none", True, False)),
    "method.params.prealign": OneOf(("icp", "centroid", "none")),
    "method.params.icp_candidates": OneOf(("all", "identity", "pca")),
    "method.params.align_frame": OneOf(_registry("kneefm.correspondence.knee_frame", "FRAMES")),
    "method.params.standardise": FLAG,
    **{f"method.params.{w}": NON_NEGATIVE for w in ("coord_weight", "normal_weight", "embed_coord_weight",
                                                   "embed_normal_weight", "alpha", "beta")},
    "method.params.k_extra": NON_NEGATIVE_COUNT,
    "method.params.max_iter": COUNT,
    "method.params.method": OneOf(("point_to_point", "point_to_plane")),
    "method.params.candidates": OneOf(("all", "identity", "pca")),
    "method.params.distances_mm.*": POSITIVE,
    "method.params.distance_fractions.*": POSITIVE,
    "method.params.coarse_iter": COUNT,
    "method.params.n_coarse": COUNT,
    "method.params.n_fine": COUNT_OR_NULL,
    "method.params.seed": INTEGER,
    "method.params.max_rotation_deg": Number(0, 180, nullable=True),
    "method.params.margin": SHARE,
    "method.params.tolerance": POSITIVE,
    # conf/model/fmnet.yaml (kneefm.runs.fmnet, kneefm.models.fmnet)
    "model.extractor.name": OneOf(_registry("kneefm.models.extractors", "EXTRACTORS")),
    "model.extractor.kwargs.width": COUNT,
    "model.extractor.kwargs.n_layers": COUNT,
    "model.extractor.kwargs.n_blocks": COUNT,
    "model.solver": OneOf(_registry("kneefm.models.fm_layer", "SOLVERS")),
    "model.ridge": NON_NEGATIVE,
    "model.normalization": OneOf(_registry("kneefm.models.losses", "NORMALIZATIONS")),
    "model.optimizer.lr": POSITIVE,
    "model.supervision": OneOf(("icp", "gt")),
    "model.train_vertices": OneOf(("auto", "sampled", "all")),
    "model.batch_size": COUNT,
    # conf/model/deep_fmap.yaml (kneefm.runs.deep_fmap, kneefm.models.deep_fmap)
    "model.inputs": NonEmpty(),
    "model.inputs.*": OneOf(_registry("kneefm.models.deep_fmap", "INPUTS")),
    "model.loss": OneOf(_registry("kneefm.runs.deep_fmap", "LOSSES")),
    "model.soft_error_weight": NON_NEGATIVE,
    "model.net.width": COUNT,
    "model.net.out_dim": COUNT,
    "model.net.n_blocks": COUNT,
    "model.net.dropout": FLAG,
    "model.net.lam": NON_NEGATIVE,
    "model.net.gamma": POSITIVE,
    **{f"model.unsupervised.{w}": NON_NEGATIVE for w in ("w_bij", "w_orth", "w_lap", "w_couple")},
    "model.unsupervised.tau": POSITIVE,
    "model.partial_area_ratio": Number(0, 1, open_low=True, nullable=True),
    "model.k_eig": COUNT,
    "model.coupling_samples": COUNT_OR_NULL,
    "model.lr": POSITIVE,
    "model.augment_rotation_deg": ANGLE_DEG,
    "model.pointmap": OneOf(_registry("kneefm.models.deep_fmap", "POINTMAPS")),
    "model.feature_weight": NON_NEGATIVE,
    "model.feature_dims": COUNT_OR_NULL,
    "model.tta_steps": NON_NEGATIVE_COUNT,
    "model.tta_lr": POSITIVE,
    # both learned methods
    "model.n_train_subjects": Number(low=2, integer=True),  # training_subjects needs two
    "model.n_val_pairs": NON_NEGATIVE_COUNT,
    "model.n_samples": COUNT,
    "model.n_anchors": COUNT,
    "model.max_train_pairs": Number(low=2, integer=True, nullable=True),   # one pair both ways, or null: all
    "model.use_best": FLAG,
    # conf/trainer (steps of the learned methods; -1: Lightning's "no limit")
    "trainer.max_steps": Number(low=-1, integer=True),
}


#: ``key -> bound key``: a value that may not exceed another's (spectral sizes cannot exceed the
#: eigenpairs every shape stores, ``shape.k``; DiffusionNet's ``k_eig`` would be cut to it silently)
RUN_LIMITS: dict[str, str] = {
    "method.params.k": "shape.k",
    "method.params.zoomout_k_max": "shape.k",
    "method.params.zoomout_k_start": "shape.k",
    "model.k_eig": "shape.k",
}


# ---------------------------------------------------------------------------------- checking
_ABSENT = object()


def _child(node, key: str):
    """``node[key]`` resolved, or :data:`_ABSENT` where the key is absent or ``???``."""
    if not isinstance(node, Mapping) or key not in node:
        return _ABSENT
    if isinstance(node, DictConfig) and OmegaConf.is_missing(node, key):
        return _ABSENT
    return node[key]


def _items(node) -> Iterator[tuple[str, Any]]:
    """``(suffix, item)`` of every item of a list (``[i]``) or mapping (``.key``) node."""
    if isinstance(node, Mapping):
        yield from ((f".{k}", node[k]) for k in node)
    elif isinstance(node, Sequence) and not isinstance(node, str):
        yield from ((f"[{i}]", item) for i, item in enumerate(node))


def values_at(node, key: str, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """``(full key, plain value)`` of every value the dotted ``key`` (``*``: every item) names
    under ``node``; nothing for absent keys."""
    head, _, rest = key.partition(".")
    if head == "*":
        children = [(prefix + suffix, item) for suffix, item in _items(node)]
    else:
        child = _child(node, head)
        children = [] if child is _ABSENT else [(f"{prefix}.{head}" if prefix else head, child)]
    for name, child in children:
        if rest:
            yield from values_at(child, rest, name)
        else:
            container = isinstance(child, (DictConfig, ListConfig))
            yield name, OmegaConf.to_container(child, resolve=True) if container else child


def check_options(node, table: Mapping[str, Any], prefix: str = "") -> None:
    """Raise :class:`KneeFMError` for the first value under ``node`` that breaks its rule in
    ``table`` (keys relative to ``node``; messages name them under ``prefix``)."""
    for key, rule in table.items():
        for name, value in values_at(node, key, prefix):
            problem = rule.problem(value)
            if problem is not None:
                raise KneeFMError(f"{name}={_shown(value)} {problem}: expected {rule.expected()}")


def validate_ssm(ssm_cfg) -> None:
    """Raise :class:`KneeFMError` naming the key when the ``ssm`` node has an unknown key, a value
    of the wrong type (:class:`SSMConfig`) or a value outside its choices or range
    (:data:`SSM_OPTIONS`)."""
    try:
        OmegaConf.merge(OmegaConf.structured(SSMConfig), ssm_cfg)
    except OmegaConfBaseException as exc:
        key = getattr(exc, "full_key", None) or getattr(exc, "key", None)
        where = f"ssm.{key}" if key else "ssm"
        raise KneeFMError(f"bad setting {where}: {str(exc).splitlines()[0]}") from None
    check_options(ssm_cfg, SSM_OPTIONS, prefix="ssm")


def check_limits(node, limits: Mapping[str, str]) -> None:
    """Raise :class:`KneeFMError` for the first ``key`` of ``limits`` whose value exceeds its bound
    key's (both present and numbers; rules of their own are checked by :func:`check_options`)."""
    for key, bound_key in limits.items():
        bounds = [b for _, b in values_at(node, bound_key) if isinstance(b, (int, float))]
        for name, value in values_at(node, key):
            if bounds and isinstance(value, (int, float)) and value > bounds[0]:
                raise KneeFMError(f"{name}={_shown(value)} exceeds {bound_key}={_shown(bounds[0])}: expected at "
                                  f"most {bound_key} (raise {bound_key}, the eigenpairs every shape stores, or lower "
                                  f"{name})")


def validate_config(cfg) -> None:
    """Every check of a ``train.py`` run config: :func:`validate_ssm`, :data:`RUN_OPTIONS`, then
    :data:`RUN_LIMITS`."""
    validate_ssm(cfg.ssm)
    check_options(cfg, RUN_OPTIONS)
    check_limits(cfg, RUN_LIMITS)
