"""``predict(cfg)``: a trained run's shape model applied to new segmentations (``predict.py``).

``task=regularise`` (Sec. 4.2): :func:`kneefm.applications.seg_regularisation.regularise_segmentation`
-> ``regularised.nii.gz`` (M_R), ``model_fit.nii.gz`` (M_SSM), ``fit_<S>.ply`` (world mm).
``task=complete`` (Sec. 4.3): :func:`kneefm.applications.completion.complete_structures` on the
observed structures -> ``predicted_<S>.ply`` (vertex colours: the posterior sd on cividis, 0 to
its maximum), ``predicted_<S>_std.npy`` (per-vertex posterior sd, mm), ``completed.nii.gz`` (the
predicted structures voxelised into the input's empty voxels). Left and right knees, and one
tibial-cartilage label to split, are bridged by :mod:`kneefm.runs.predict_inputs`: every output is
in the input's own world frame and label convention.
Both write ``report.json``, per subject into ``<output dir>/<id>/``. Label values are the run's
``data.labels`` (``run.yaml``) unless ``predict.labels`` is set.
"""

from __future__ import annotations

import json
import logging
import time
import warnings
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from kneefm.applications.completion import complete_structures, outlier_warnings
from kneefm.applications.mesh_eval import mask_scores
from kneefm.applications.seg_regularisation import regularise_segmentation, segmentation_meshes
from kneefm.data.io import LABEL_MAP_SUFFIXES, list_preview, read_label_map, strip_suffix, write_label_map
from kneefm.errors import KneeFMError
from kneefm.evaluation import voxelize_structures
from kneefm.export.ply import write_ply
from kneefm.geometry.meshing import MeshingParams
from kneefm.progress import progress
from kneefm.runs.evaluate import RUN_RECORD
from kneefm.data.sides import parse_side, read_sides_csv
from kneefm.plotting import MAGNITUDE_CMAP as SD_CMAP
from kneefm.plotting import value_colours
from kneefm.runs.predict_inputs import PLATES, PredictInput, model_side, prepare_input
from kneefm.runs.preflight import check_writable_dir
from kneefm.ssm.model import ShapeModel
from kneefm.structures import DEFAULT_LABELS

log = logging.getLogger(__name__)
TASKS = ("regularise", "complete")
DEFAULT_REG_WEIGHT = 1.0e3


# ---------------------------------------------------------------------------------- loading
def _run_config(run_dir: Path) -> DictConfig:
    """The run's full Hydra config (``.hydra/config.yaml``), empty if absent."""
    path = run_dir / ".hydra" / "config.yaml"
    return OmegaConf.load(path) if path.exists() else OmegaConf.create({})


def load_run(run_dir: str | Path, model_key: str):
    """``(model, record, run config)`` of a train.py run directory (clear errors for what is missing)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise KneeFMError("run directory not found (pass run=<a directory written by train.py>)", path=str(run_dir))
    record_path = run_dir / RUN_RECORD
    if not record_path.exists():
        raise KneeFMError(f"no {RUN_RECORD} in the run directory: it was not written by train.py", path=str(run_dir))
    path = run_dir / "ssm_models" / f"{model_key}.npz"
    if not path.exists():
        have = sorted(p.stem for p in (run_dir / "ssm_models").glob("*.npz"))
        raise KneeFMError(f"no saved model {model_key!r} (ssm_models/{model_key}.npz; saved: {have or 'none'}): "
                          "rerun train.py (or eval.py run=<dir>) with ssm.save_models=true, or choose "
                          "predict.model=<one of those saved>", path=str(run_dir))
    model = ShapeModel.load(path)
    missing_faces = [s for s in model.structures if s not in model.faces]
    if missing_faces:
        raise KneeFMError(f"the saved model has no template faces for {missing_faces}", path=str(path))
    return model, OmegaConf.load(record_path), _run_config(run_dir)


def label_values(cfg: DictConfig, record: DictConfig, model: ShapeModel, split_label: int | None = None
                 ) -> dict[str, int]:
    """``{structure: label}`` of the model's structures: ``predict.labels``, else the run's ``data.labels``
    (without TCM / TCL when they are split from one tibial label, :mod:`kneefm.runs.predict_inputs`)."""
    labels = cfg.predict.get("labels") or record.data.get("labels")
    if not labels:
        log.warning("the run records no data.labels: using the default labels %s", DEFAULT_LABELS)
        labels = DEFAULT_LABELS
    labels = {str(k): int(v) for k, v in dict(labels).items()}
    split = set(PLATES) if split_label is not None else set()
    missing = [s for s in model.structures if s not in labels and s not in split]
    if missing:
        raise KneeFMError(f"no label value for the model's structures {missing} (labels {labels}): "
                          "set predict.labels={FB: 1, ...}")
    return {s: labels[s] for s in model.structures if s in labels}


def input_sides(cfg: DictConfig, files: list[Path], record: DictConfig) -> dict[Path, str]:
    """Each input's knee side: ``predict.knee_sides`` (a CSV of ``id,side``, id = the file name
    without its suffix), else ``predict.knee_side``, else the run's ``data.knee_side`` (inputs like
    the run's own subjects), else right."""
    default = parse_side(cfg.predict.get("knee_side") or record.data.get("knee_side") or "right")
    csv_path = cfg.predict.get("knee_sides")
    listed = read_sides_csv(csv_path) if csv_path else {}
    return {f: listed.get(strip_suffix(f), default) for f in files}


def split_label_of(cfg: DictConfig, record: DictConfig) -> int | None:
    """The tibial-cartilage label to split: ``predict.split_tibial_cartilage``, else the run's."""
    value = cfg.predict.get("split_tibial_cartilage")
    if value is None:
        value = record.data.get("split_tibial_cartilage")
    return None if value is None else int(value)


def input_files(path: str | Path) -> list[Path]:
    """One label map, or every label map in a folder (sorted)."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.is_file() and p.name.lower().endswith(LABEL_MAP_SUFFIXES))
        if not files:
            raise KneeFMError(f"no label maps ({', '.join(LABEL_MAP_SUFFIXES)}) in the folder", path=str(path))
        return files
    if not path.exists():
        raise KneeFMError("input not found (input=<a label map or a folder of them>)", path=str(path))
    return [path]


def _settings(cfg: DictConfig, run_cfg: DictConfig) -> dict:
    p = cfg.predict
    reg = p.get("reg_weight")
    if reg is None:
        reg = OmegaConf.select(run_cfg, "ssm.applications.reg_weight", default=DEFAULT_REG_WEIGHT)
    shape = OmegaConf.select(run_cfg, "shape", default=None) or {}
    meshing = MeshingParams.from_config(shape)
    return {"reg_weight": float(reg), "meshing": meshing, "max_iter": int(p.max_iter),
            "rms_bound_mm": float(p.rms_bound_mm), "sd_bound": float(p.sd_bound),
            "structures": None if p.get("structures") is None else [str(s) for s in p.structures]}


# ---------------------------------------------------------------------------------- per subject
def _present(labels: np.ndarray, values: dict[str, int], path: Path) -> list[str]:
    """Model structures with at least one voxel; none at all is an error naming the labels found."""
    found = np.unique(labels)
    present = [s for s, v in values.items() if v in found]
    if not present:
        raise KneeFMError(f"no label of the model in the file: labels present {list_preview(found[found != 0])}, "
                          f"expected {values} (another label convention? set predict.labels)", path=str(path))
    return present


def _json_float(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def _warn(warns: list[str], path: Path) -> list[str]:
    for w in warns:
        log.warning("%s: subject far outside the model: %s", path, w)
    return warns


def regularise_subject(model, values, knee: PredictInput, path: Path, out: Path, s: dict) -> dict:
    present = _present(knee.labels, values, path)
    t0 = time.perf_counter()
    res = regularise_segmentation(model, knee.labels, knee.affine, values, s["reg_weight"], meshing=s["meshing"],
                                  max_iter=s["max_iter"])
    seconds = time.perf_counter() - t0
    write_label_map(out / "regularised.nii.gz", knee.output_labels(res.refined_labels), knee.original.affine)
    write_label_map(out / "model_fit.nii.gz", knee.output_labels(res.model_labels), knee.original.affine)
    for name, pts in model.split(res.fit.points).items():
        write_ply(out / f"fit_{name}.ply", *knee.output_mesh(pts, model.faces[name]))
    scores = {}
    for name, v in values.items():
        if name not in present:
            continue
        ref = knee.labels == v
        scores[name] = {k: {m: _json_float(x) for m, x in mask_scores(lab == v, ref, knee.affine).items()}
                        for k, lab in (("regularised", res.refined_labels), ("model_fit", res.model_labels))}
    rms = float(res.fit.history[-1]) if res.fit.history else None
    warns = _warn(outlier_warnings(model, res.fit.b, rms, s["rms_bound_mm"], s["sd_bound"]), path)
    return {"reg_weight": s["reg_weight"], "scores": scores, "fit_seconds": seconds, "iterations": int(res.fit.n_iter),
            "converged": bool(res.fit.converged), "fit_mean_distance_mm": rms, "observed": list(res.fit.observed),
            "absent": [n for n in values if n not in present], "skipped": res.skipped, "warnings": warns}


def complete_subject(model, values, knee: PredictInput, path: Path, out: Path, s: dict) -> dict:
    present = _present(knee.labels, values, path)
    t0 = time.perf_counter()
    meshes, skipped = segmentation_meshes(knee.labels, knee.affine, {n: values[n] for n in present}, s["meshing"])
    missing = [n for n in values if n not in meshes]
    if not missing:
        raise KneeFMError(f"task=complete: every structure of the model {list(values)} is in the segmentation, "
                          "nothing to predict (task=regularise?)", path=str(path))
    named = s["structures"]
    if named is not None:
        unknown = [n for n in named if n not in values]
        if unknown:
            raise KneeFMError(f"predict.structures {unknown} are not structures of the model {list(values)}")
        for n in missing:
            if n not in named:
                why = f"present but not meshable: {skipped[n]}" if n in skipped else "absent"
                raise KneeFMError(f"missing from the segmentation ({why}) but not among predict.structures={named} "
                                  "(name it there to predict it)",
                                  path=str(path), structure=n)
        predict = list(named)
    else:
        predict = missing
    for n in skipped:
        log.warning("%s: %s could not be meshed (%s): predicted", path, n, skipped[n])
    done = complete_structures(model, meshes, predict, s["reg_weight"], s["max_iter"])
    seconds = time.perf_counter() - t0
    pred = done.prediction
    report = {"predicted": {}, "observed": list(done.observed), "fit_rms_observed_mm": float(pred.rms_observed),
              "fit_mean_distance_mm": float(done.fit.history[-1]) if done.fit.history else None,
              "iterations": int(done.fit.n_iter), "converged": bool(done.fit.converged), "seconds": seconds,
              "reg_weight": s["reg_weight"], "skipped": skipped}
    completed = np.asarray(knee.labels).copy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        voxels = voxelize_structures({n: (done.points(n), model.faces[n]) for n in done.predicted},
                                     knee.labels.shape, knee.affine, {n: values[n] for n in done.predicted})
    for n in done.predicted:
        pts, sd = done.points(n), done.std(n)
        sd_max = float(sd.max())
        write_ply(out / f"predicted_{n}.ply", *knee.output_mesh(pts, model.faces[n]),
                  colours=value_colours(sd, 0.0, max(sd_max, 1e-9)))
        np.save(out / f"predicted_{n}_std.npy", sd)
        fill = (voxels == values[n]) & (completed == 0)
        completed[fill] = values[n]
        report["predicted"][n] = {"mean_sd_mm": float(sd.mean()), "max_sd_mm": sd_max,
                                  "n_vertices": int(len(sd)), "voxels_added": int(fill.sum()),
                                  "in_input": n in present,
                                  "colours": f"{SD_CMAP}, 0 to {sd_max:.3g} mm posterior sd"}
    write_label_map(out / "completed.nii.gz", knee.output_labels(completed), knee.original.affine)
    report["warnings"] = _warn(outlier_warnings(model, pred.b, pred.rms_observed, s["rms_bound_mm"],
                                                s["sd_bound"]), path)
    return report


# ---------------------------------------------------------------------------------- entry
def predict(cfg: DictConfig) -> None:
    task = str(cfg.task)
    if task not in TASKS:
        raise KneeFMError(f"task must be one of {TASKS}, got {task!r}")
    model, record, run_cfg = load_run(cfg.run, str(cfg.predict.model))
    split_label = split_label_of(cfg, record)
    model_values = label_values(cfg, record, model, split_label)
    s = _settings(cfg, run_cfg)
    files = input_files(cfg.input)
    sides, target_side = input_sides(cfg, files, record), model_side(record.data)
    output_dir = check_writable_dir(cfg.paths.output_dir, "output directory (paths.output_dir)")
    job = regularise_subject if task == "regularise" else complete_subject
    log.info("%s of %d label map(s) with %s of %s (labels %s, split tibial label %s, model side %s, "
             "reg_weight %g mm^2)", task, len(files), cfg.predict.model, cfg.run, model_values, split_label,
             target_side, s["reg_weight"])
    for path in progress(files, f"predict {task}"):
        knee, values = prepare_input(read_label_map(path), model_values, model.structures, sides[path], target_side,
                                     split_label)
        out = output_dir / strip_suffix(path)
        out.mkdir(parents=True, exist_ok=True)
        try:
            result = job(model, values, knee, Path(path), out, s)
        except Exception:
            if not any(out.iterdir()):
                out.rmdir()                     # no empty folder left for a refused input
            raise
        report = {"input": str(Path(path).resolve()), "run": str(Path(cfg.run).resolve()), "task": task,
                  "model": str(cfg.predict.model), "labels": values, "knee_side": knee.side,
                  "mirrored": knee.mirrored, "split_tibial_cartilage": knee.split_label, **result}
        (out / "report.json").write_text(json.dumps(report, indent=2))
    log.info("outputs in %s", output_dir)
    print(f"kneefm: predictions written to {output_dir}")
