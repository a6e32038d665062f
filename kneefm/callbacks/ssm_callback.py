"""``SSMCallback``: after a correspondence run's test stage, build SSMs and log them.

Thin Lightning layer over :func:`kneefm.callbacks.ssm_report.analyse` (all maths there and in
:mod:`kneefm.ssm`). On ``on_test_end`` (rank zero only) it reads the run's registered shapes
(``pl_module.registered``, the arrays of ``registered.npz``), runs the analysis and

- writes ``ssm.json`` (the report: every number, atomic) and, with ``ssm.save_models``, each
  model as ``ssm_models/<key>[_<structure>].npz`` to the run directory (``pl_module.output_dir``);
- logs to TensorBoard (``trainer.logger.experiment``, skipped without a logger):
  curves with the number of modes as the step, so runs of different methods overlay —
  ``ssm/<key>/compactness``, ``ssm/<key>/generalisation_mm``, ``ssm/<key>/specificity_mm``
  (per-structure parts of ``independent`` / ``somos`` as ``ssm/<key>/<S>/...``);
  summary scalars ``ssm_summary/<key>/{n_modes, compactness, generalisation_mm,
  specificity_mm, dice}`` and ``ssm_summary/<key>/{generalisation_mm, dice}/<S>``;
  images ``ssm_figures/curves``, ``ssm_figures/cca`` (more than one structure) and
  ``ssm_figures/modes/<key>``;
  hyperparameters (method, structure, ``ssm.fit.reg_weight`` ...) with the summary scalars as
  their metrics, for TensorBoard's HParams tab (a regularisation sweep side by side);
- on a :class:`KneeFMError` of the analysis (e.g. fewer than 2 training subjects) logs the
  error and writes ``{"error": ...}`` to ``ssm.json`` without failing the correspondence run;
- adds the summary scalars to ``trainer.callback_metrics`` (a sweeper's ``optimized_metric``
  may name one, e.g. ``ssm_summary/pca_pdm/generalisation_mm``).
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Mapping

import pytorch_lightning as pl

from kneefm.cache import atomic_write_text
from kneefm.callbacks.ssm_params import SSMParams
from kneefm.callbacks.ssm_report import SSMAnalysis, analyse, key_metrics
from kneefm.errors import KneeFMError
from kneefm.ssm import RegisteredSet
from kneefm.ssm.multi_structure import PDM_NAME
from kneefm.structures import STRUCTURES

log = logging.getLogger(__name__)


class SSMCallback(pl.Callback):
    """Build and evaluate the configured SSMs after ``trainer.test`` (module docstring).

    Args:
        ssm: the ``ssm`` config (see ``conf/ssm/default.yaml``) or an :class:`SSMParams`;
            validated here, so a bad setting fails before any correspondence is computed.
        hparams: extra hyperparameters to log with the metrics (e.g. method, structure).
    """

    def __init__(self, ssm: Mapping | SSMParams | None = None, hparams: Mapping | None = None):
        super().__init__()
        self.params = ssm if isinstance(ssm, SSMParams) else SSMParams.from_config(ssm)
        self.hparams = dict(hparams or {})
        self.analysis: SSMAnalysis | None = None
        self.report: dict | None = None

    # ------------------------------------------------------------------------------ Lightning
    def on_test_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if not trainer.is_global_zero:
            return
        arrays = getattr(pl_module, "registered", None)
        if not arrays:
            log.warning("SSMCallback: the module has no registered shapes; nothing to model")
            return
        registered = RegisteredSet.from_arrays(
            arrays["subject_ids"], arrays["split"], str(arrays["template_id"]),
            {s: arrays[f"{s}_points"] for s in STRUCTURES if f"{s}_points" in arrays},
            {s: arrays[f"{s}_template_faces"] for s in STRUCTURES if f"{s}_template_faces" in arrays})
        dataset = getattr(getattr(trainer, "datamodule", None), "dataset", None)
        out_dir = Path(getattr(pl_module, "output_dir", None) or trainer.default_root_dir)
        try:
            self.analysis = analysis = analyse(registered, self.params, dataset if self.params.dice else None)
        except KneeFMError as exc:
            # the correspondence run's outputs stay valid: report the SSM problem, do not fail the run
            log.error("SSM analysis skipped: %s", exc)
            atomic_write_text(out_dir / "ssm.json", json.dumps({"error": str(exc)}, indent=1))
            return
        self.report = report = analysis.report
        metrics = {f"ssm_summary/{k}": v for k, v in key_metrics(report).items()}

        writer = getattr(trainer.logger, "experiment", None) if trainer.logger is not None else None
        if writer is not None and hasattr(writer, "add_scalar"):
            log_curves(writer, report)
            log_detail_scalars(writer, report)
            if self.params.figures:
                t = time.perf_counter()
                log_figures(writer, analysis, self.hparams)
                report["timings_s"]["figures"] = time.perf_counter() - t
            params = {**self.hparams, **hparams_of(self.params)}
            if hasattr(trainer.logger, "log_hyperparams"):
                trainer.logger.log_hyperparams(params, metrics)
            else:
                for tag, v in metrics.items():
                    writer.add_scalar(tag, v, 0)
            writer.flush()
        for tag, v in metrics.items():
            trainer.callback_metrics[tag] = v

        if self.params.save_models:
            save_models(analysis, out_dir / "ssm_models")
        atomic_write_text(out_dir / "ssm.json", json.dumps(report, indent=1, sort_keys=True))
        t = report["timings_s"]
        log.info("SSM: %s (seconds: %s)", ", ".join(f"{k}={v:.4g}" for k, v in metrics.items()),
                 ", ".join(f"{k} {v:.2f}" for k, v in t.items()))


# ---------------------------------------------------------------------------------------- logging helpers
def hparams_of(params: SSMParams) -> dict:
    """The SSM settings shown in TensorBoard's HParams tab (scalars and strings only)."""
    return {"ssm.fit.reg_weight": float(params.fit_reg_weight), "ssm.fit.form": params.fit_form,
            "ssm.variance": float(params.variance), "ssm.cca_reg": float(params.cca_reg),
            "ssm.models": ",".join(m.key for m in params.models)}


def _prefix(key: str, part: str) -> str:
    return f"ssm/{key}" if part == PDM_NAME else f"ssm/{key}/{part}"


def log_curves(writer, report: dict) -> None:
    """Scalar series with the number of modes as the step (module docstring)."""
    for key, m in report["models"].items():
        for part, e in m["parts"].items():
            pre = _prefix(key, part)
            for j, v in enumerate(e["compactness"], start=1):
                writer.add_scalar(f"{pre}/compactness", v, j)
            if part != PDM_NAME:  # the scheme-level series below is the PDM's own
                for j, v in zip(e.get("generalisation", {}).get("n_modes", []), e.get("generalisation", {}).get("mm", [])):
                    writer.add_scalar(f"{pre}/generalisation_mm", v, j)
                for j, v in zip(e.get("specificity", {}).get("n_modes", []), e.get("specificity", {}).get("mm", [])):
                    writer.add_scalar(f"{pre}/specificity_mm", v, j)
        for name in ("generalisation", "specificity"):
            series = m.get(name)
            if series:
                for j, v in zip(series["n_modes"], series["mm"]):
                    writer.add_scalar(f"ssm/{key}/{name}_mm", v, j)


def log_detail_scalars(writer, report: dict) -> None:
    """Per-structure fit distance and Dice at the kept number of modes (step 0)."""
    for key, m in report["models"].items():
        fit = m.get("fit", {})
        for s, v in fit.get("per_structure_mm", {}).items():
            writer.add_scalar(f"ssm_summary/{key}/generalisation_mm/{s}", v, 0)
        for s, v in fit.get("dice", {}).get("per_structure", {}).items():
            writer.add_scalar(f"ssm_summary/{key}/dice/{s}", v, 0)


def log_figures(writer, analysis: SSMAnalysis, hparams: Mapping | None = None) -> None:
    """Curves, CCA matrix and modes images (:mod:`kneefm.callbacks.ssm_figures`)."""
    from kneefm.callbacks.ssm_figures import correlation_figure, curves_figure, modes_figure, modes_rows

    hp = dict(hparams or {})
    title = " ".join(str(hp[k]) for k in ("method", "structure") if k in hp)
    p = analysis.params
    writer.add_image("ssm_figures/curves", curves_figure(analysis.report, title), 0, dataformats="HWC")
    if analysis.correlations is not None:
        writer.add_image("ssm_figures/cca", correlation_figure(analysis.correlations, analysis.structures,
                                                               f"CCA correlations {title}".strip()),
                         0, dataformats="HWC")
    for key, models in analysis.models.items():
        img = modes_figure(modes_rows(key, models, p.figure_n_modes), p.figure_sds, p.figure_max_points,
                           f"{key} {title}".strip())
        writer.add_image(f"ssm_figures/modes/{key}", img, 0, dataformats="HWC")


def save_models(analysis: SSMAnalysis, directory: Path) -> list[Path]:
    """Each model as ``<key>.npz`` (PDM) or ``<key>_<structure>.npz`` (:meth:`ShapeModel.save`)."""
    paths = []
    for key, models in analysis.models.items():
        for part, model in models.items():
            name = key if part == PDM_NAME else f"{key}_{part}"
            paths.append(model.save(directory / f"{name}.npz"))
    return paths


__all__ = ["SSMCallback", "hparams_of", "log_curves", "log_detail_scalars", "log_figures", "save_models"]
