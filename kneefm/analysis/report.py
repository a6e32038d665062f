"""The SSM analysis of one correspondence run: align, build the configured models, measure them.

Plain numpy (no Lightning): :func:`analyse` returns an :class:`SSMAnalysis` (models, aligned
shapes, reconstructions, and the JSON-able ``report``); :func:`ssm_report` returns the report
alone. The callback (:mod:`kneefm.callbacks.ssm_callback`) and ``eval.py`` log and save it.

Steps (the paper's Sec. 2.2 and experiment 4.1):

1. Alignment. Joint GPA of the training subjects, all structures as one point cloud, no
   reflection, no scaling by default (:func:`kneefm.ssm.generalized_procrustes`). Each test
   subject is aligned rigidly to the GPA mean (:func:`kneefm.ssm.procrustes_align`, which is
   GPA's own last step for a new shape), so test shapes never influence the model. Every
   subject's transform ``aligned = s X R^T + t`` is kept to map reconstructions back.
2. CCA. With more than one structure, the mean canonical correlations between the
   structures' PCA scores (``cca_variance``, regularisation ``cca_reg``;
   :func:`kneefm.ssm.structure_correlations`): the paper's Fig. 4 and the SOMOS weights.
3. Models. For each configured ``{method, scheme}``: ``rpca`` first replaces the training
   shapes by their low-rank part (principal component pursuit, computed once per run), then
   :func:`kneefm.ssm.build_models` gives one model (``pdm``, part "all") or one model per
   structure (``independent`` / ``somos``, parts = structures), keeping ``variance``
   (or exactly ``n_modes``) of the variance. With a single structure every scheme is the PDM,
   so only ``pdm`` models are built.
4. Measures per part (model), with distances over the part's own rows (its structure, or all):
   compactness ``C(m)``; generalisation ``G(m)`` of the test shapes by exact projection
   (m = 1..c); specificity ``S(m)`` at a few mode counts (``specificity.n_modes`` that are <= c,
   and c) — see :mod:`kneefm.ssm.metrics` for the formulas.
5. Configured fit. Each test shape is reconstructed at the kept number of modes by
   ``fit_shapes(model, aligned_test, reg_weight=fit.reg_weight, form=fit.form)`` (exact, hence equal
   to ``G(c)``, when reg_weight = 0). A scheme's reconstruction takes each structure's rows from
   the part that models it. Reported: mean vertex distance per subject, per structure and pooled.
6. Dice (``dice``). The reconstruction is mapped back to the subject's world frame, voxelised on
   its image grid and compared with its ground-truth masks
   (:mod:`kneefm.analysis.reconstruction_dice`), for up to ``dice_max_subjects`` test subjects.

Scheme-level curves of per-structure schemes combine parts by vertex count: for the mean
distance ``sum_S n_S d_S / sum_S n_S`` (exactly the pooled mean vertex distance for
generalisation), each part at ``min(m, c_S)`` modes (specificity: at the configured counts and at
the largest kept count). Specificity combined this way matches each structure to its nearest
training structure on its own; ``specificity_at_kept_mm`` takes every part at its own c_S.

Shapes: registered N subjects x n stacked vertices; aligned_train (N_train, n, 3),
aligned_test (N_test, n, 3), reconstructions[key] (N_test, n, 3).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from kneefm.analysis.reconstruction_dice import TruthMasks, reconstruction_dice
from kneefm.analysis.params import ModelSpec, SSMParams
from kneefm.errors import KneeFMError
from kneefm.ssm import (RegisteredSet, ShapeModel, build_models, compactness, fit_shapes, generalisation,
                        generalized_procrustes, procrustes_align, specificity, structure_correlations)
from kneefm.ssm.metrics import paired_distance
from kneefm.ssm.multi_structure import PDM_NAME
from kneefm.ssm.rpca import robust_low_rank

log = logging.getLogger(__name__)


@dataclass
class SSMAnalysis:
    """Everything the analysis computed; ``report`` is the JSON-able summary (``ssm.json``)."""

    params: SSMParams
    structures: tuple[str, ...]
    slices: dict[str, slice]
    faces: dict[str, np.ndarray]
    train_ids: list[str]
    test_ids: list[str]
    aligned_train: np.ndarray                     # (N_train, n, 3)
    aligned_test: np.ndarray                      # (N_test, n, 3)
    transforms: dict[str, tuple]                  # id -> (R (3,3), t (3,), s): aligned = s X R^T + t
    correlations: np.ndarray | None               # (m, m) Fig. 4 matrix, or None for one structure
    models: dict[str, dict[str, ShapeModel]]      # key -> part ("all" or structure) -> model
    reconstructions: dict[str, np.ndarray]        # key -> (N_test, n, 3) configured fit
    report: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------- helpers
def _part_structures(part: str, structures) -> list[str]:
    return list(structures) if part == PDM_NAME else [part]


def _combine(values: dict[str, np.ndarray], weights: dict[str, int], distance: str) -> np.ndarray:
    """Pool per-part distances by vertex count (mean: weighted mean; rms: sqrt of weighted mean square)."""
    total = float(sum(weights.values()))
    if distance == "rms":
        return np.sqrt(sum(weights[p] * np.asarray(v) ** 2 for p, v in values.items()) / total)
    return sum(weights[p] * np.asarray(v) for p, v in values.items()) / total


def _floats(a) -> list[float]:
    return [float(x) for x in np.asarray(a, dtype=np.float64).reshape(-1)]


def _effective_specs(params: SSMParams, n_structures: int) -> list[ModelSpec]:
    if n_structures > 1:
        return list(params.models)
    seen, out = set(), []
    for spec in params.models:  # one structure: every scheme is the PDM
        if spec.method not in seen:
            seen.add(spec.method)
            out.append(ModelSpec(spec.method, "pdm"))
    return out


# ---------------------------------------------------------------------------------------------- stages
def align_subjects(registered: RegisteredSet, scaling: bool = False):
    """GPA of the training subjects; test subjects aligned to the GPA mean (module docstring, step 1).

    Returns ``(train_ids, test_ids, aligned_train, aligned_test, transforms, gpa_result, slices)``.
    """
    stacked, slices = registered.stack()
    is_train = registered.split == "train"
    train_ids = registered.subject_ids[is_train].tolist()
    test_ids = registered.subject_ids[~is_train].tolist()
    if len(train_ids) < 2:
        raise KneeFMError(f"an SSM needs at least 2 training subjects, the run has {len(train_ids)}",
                          path=registered.path)
    gpa = generalized_procrustes(stacked[is_train], scaling=scaling)
    transforms = {i: (gpa.rotations[k], gpa.translations[k], float(gpa.scales[k])) for k, i in enumerate(train_ids)}
    aligned_test = np.empty((len(test_ids),) + stacked.shape[1:])
    for k, (i, x) in enumerate(zip(test_ids, stacked[~is_train])):
        r, t, s = procrustes_align(x, gpa.mean, scaling=scaling)
        aligned_test[k] = s * x @ r.T + t
        transforms[i] = (r, t, s)
    return train_ids, test_ids, gpa.aligned, aligned_test, transforms, gpa, slices


def build_configured_models(aligned_train: np.ndarray, slices: dict[str, slice], faces: dict[str, np.ndarray],
                            params: SSMParams, correlations: np.ndarray | None) -> dict[str, dict[str, ShapeModel]]:
    """The configured models (module docstring, step 3); RPCA's low-rank part is computed once."""
    specs = _effective_specs(params, len(slices))
    data = {"pca": aligned_train}
    corr = {"pca": correlations}
    out = {}
    for spec in specs:
        if spec.method not in data:  # rpca
            flat = aligned_train.reshape(len(aligned_train), -1)
            low, _ = robust_low_rank(flat, **params.rpca)
            data["rpca"] = low.reshape(aligned_train.shape)
        x = data[spec.method]
        c = None
        if spec.scheme == "somos":
            if corr.get(spec.method) is None:
                corr[spec.method] = structure_correlations(x, slices, params.cca_variance, params.cca_reg)
            c = corr[spec.method]
        models = build_models(x, slices, spec.scheme, "pca", params.variance, params.n_modes, faces,
                              correlations=c)
        for m in models.values():
            m.method = spec.method
        out[spec.key] = models
    return out


def evaluate_part(model: ShapeModel, part: str, structures, aligned_train: np.ndarray, aligned_test: np.ndarray,
                  params: SSMParams) -> tuple[dict, np.ndarray | None]:
    """Compactness, generalisation curve, specificity and the configured fit of one model part.

    Specificity is evaluated at ``min(m, c)`` for ``m`` in ``specificity.n_modes`` and at ``c``.
    Returns ``(entry, fitted (N_test, n, 3) or None)``; distances over the part's own rows.
    """
    names = _part_structures(part, structures)
    rows = model.vertex_rows(names)
    c = model.n_modes
    entry = {"structures": names, "n_modes": int(c), "eigenvalues": _floats(model.eigenvalues),
             "compactness": _floats(compactness(model))}
    t0 = time.perf_counter()
    fitted = None
    if len(aligned_test):
        gen = generalisation(model, aligned_test, n_modes=np.arange(1, c + 1), align=False,
                             distance=params.distance, structures=names)
        entry["generalisation"] = {"n_modes": gen["n_modes"].tolist(), "mm": _floats(gen["distance"]),
                                   "per_subject_mm": np.asarray(gen["per_shape"]).tolist()}
        fitted = np.stack([fit.points for fit in fit_shapes(model, aligned_test, reg_weight=params.fit_reg_weight,
                                                            form=params.fit_form)])
        d = paired_distance(fitted[:, rows], aligned_test[:, rows], params.distance)
        entry["fit"] = {"n_modes": int(c), "generalisation_mm": float(d.mean()), "per_subject_mm": _floats(d)}
    t1 = time.perf_counter()
    if params.specificity_n_samples > 0:
        ms = sorted({min(int(m), c) for m in params.specificity_n_modes} | {c})
        spec = specificity(model, aligned_train, n_modes=ms, n_samples=params.specificity_n_samples,
                           distribution=params.specificity_distribution, rng=params.specificity_seed,
                           distance=params.distance, structures=names, candidates=params.specificity_candidates)
        entry["specificity"] = {"n_modes": [int(m) for m in spec["n_modes"]], "mm": _floats(spec["specificity"]),
                                "std_mm": _floats(spec["std"])}
    entry["_seconds"] = {"generalisation": t1 - t0, "specificity": time.perf_counter() - t1}
    return entry, fitted


def summarise_scheme(parts: dict[str, dict], models: dict[str, ShapeModel], fitted: dict[str, np.ndarray | None],
                     aligned_test: np.ndarray, test_ids: list[str], structures, slices, params: SSMParams):
    """Scheme-level curves and kept values; the scheme's reconstruction (module docstring, steps 4-5)."""
    weights = {p: len(models[p].vertex_rows(_part_structures(p, structures))) for p in parts}
    out: dict = {}
    kept_modes = {p: parts[p]["n_modes"] for p in parts}
    out["n_modes"] = int(sum(kept_modes.values()))
    out["compactness_at_kept"] = float(np.mean([parts[p]["compactness"][-1] for p in parts]))
    reconstruction = None
    if len(aligned_test):
        max_c = max(kept_modes.values())
        curve = {p: np.asarray(parts[p]["generalisation"]["per_subject_mm"]) for p in parts}  # (c_p, K)
        at_m = {p: np.stack([curve[p][min(m, kept_modes[p]) - 1] for m in range(1, max_c + 1)]) for p in parts}
        per_m = _combine(at_m, weights, params.distance)  # (max_c, K)
        out["generalisation"] = {"n_modes": list(range(1, max_c + 1)), "mm": _floats(per_m.mean(1))}
        reconstruction = np.empty_like(aligned_test)
        for p in parts:
            rows = models[p].vertex_rows(_part_structures(p, structures))
            reconstruction[:, rows] = fitted[p][:, rows]
        d = paired_distance(reconstruction, aligned_test, params.distance)
        per_structure = {s: float(paired_distance(reconstruction[:, sl], aligned_test[:, sl], params.distance).mean())
                         for s, sl in slices.items()}
        out["fit"] = {"reg_weight": params.fit_reg_weight, "form": params.fit_form,
                      "generalisation_mm": float(d.mean()), "per_structure_mm": per_structure,
                      "per_subject_mm": dict(zip(test_ids, _floats(d)))}
    if all("specificity" in parts[p] for p in parts):
        # at the configured counts m (each part at min(m, c_part)) and at the largest kept count
        max_c = max(kept_modes.values())
        ms = sorted({min(int(m), max_c) for m in params.specificity_n_modes} | {max_c})
        lookup = {p: dict(zip(parts[p]["specificity"]["n_modes"], parts[p]["specificity"]["mm"])) for p in parts}
        vals = [float(_combine({p: lookup[p][min(m, kept_modes[p])] for p in parts}, weights, params.distance))
                for m in ms]
        out["specificity"] = {"n_modes": ms, "mm": vals}
        out["specificity_at_kept_mm"] = float(_combine({p: parts[p]["specificity"]["mm"][-1] for p in parts},
                                                       weights, params.distance))
    return out, reconstruction


def dice_scores(reconstructions: dict[str, np.ndarray], test_ids: list[str], transforms: dict, slices, faces,
                dataset, max_subjects: int | None) -> dict[str, dict]:
    """Dice per model key, structure and subject (each label map and its ground-truth masks read
    once). Returns key -> entry."""
    ids = test_ids if max_subjects is None else test_ids[:max_subjects]
    per = {key: {} for key in reconstructions}
    for k, sid in enumerate(ids):
        label_map = dataset.read(sid)
        truth = TruthMasks.read(label_map, dataset, slices)   # once per subject, for every model
        r, t, s = transforms[sid]
        for key, rec in reconstructions.items():
            aligned = {name: rec[k, sl] for name, sl in slices.items()}
            per[key][sid] = reconstruction_dice(aligned, faces, r, t, s, label_map, dataset, truth)
    out = {}
    for key, subj in per.items():
        if not subj:
            continue
        by_structure = {s: float(np.mean([d[s] for d in subj.values()])) for s in slices}
        out[key] = {"n_subjects": len(subj), "mean": float(np.mean(list(by_structure.values()))),
                    "per_structure": by_structure, "per_subject": subj}
    return out


# ---------------------------------------------------------------------------------------------- entry points
def analyse(registered: RegisteredSet, params: SSMParams | dict | None = None, dataset=None) -> SSMAnalysis:
    """Run the whole analysis (module docstring). ``dataset`` (with ``read`` / ``structure_mask``)
    enables Dice; without it Dice is skipped."""
    if not isinstance(params, SSMParams):
        params = SSMParams.from_config(params)
    timings: dict[str, float] = {}
    t = time.perf_counter()
    train_ids, test_ids, aligned_train, aligned_test, transforms, gpa, slices = align_subjects(
        registered, params.gpa_scaling)
    timings["gpa"] = time.perf_counter() - t
    structures = tuple(slices)
    faces = registered.stacked_faces()

    t = time.perf_counter()
    correlations = None
    if len(structures) > 1:
        correlations = structure_correlations(aligned_train, slices, params.cca_variance, params.cca_reg)
    timings["cca"] = time.perf_counter() - t

    t = time.perf_counter()
    models = build_configured_models(aligned_train, slices, faces, params, correlations)
    timings["models"] = time.perf_counter() - t

    if not test_ids:
        log.warning("no test subjects: generalisation and Dice are skipped")
    report_models, reconstructions = {}, {}
    timings["generalisation"] = timings["specificity"] = 0.0
    for key, parts_models in models.items():
        parts, fitted = {}, {}
        for part, model in parts_models.items():
            parts[part], fitted[part] = evaluate_part(model, part, structures, aligned_train, aligned_test, params)
            sec = parts[part].pop("_seconds")
            timings["generalisation"] += sec["generalisation"]
            timings["specificity"] += sec["specificity"]
        spec_method, spec_scheme = key.split("_", 1)
        summary, rec = summarise_scheme(parts, parts_models, fitted, aligned_test, test_ids, structures, slices,
                                        params)
        report_models[key] = {"method": spec_method, "scheme": spec_scheme, "parts": parts, **summary}
        if rec is not None:
            reconstructions[key] = rec

    t = time.perf_counter()
    if params.dice and dataset is not None and reconstructions and params.dice_max_subjects != 0:
        for key, entry in dice_scores(reconstructions, test_ids, transforms, slices, faces, dataset,
                                      params.dice_max_subjects).items():
            report_models[key]["fit"]["dice"] = entry
    timings["dice"] = time.perf_counter() - t

    report = {
        "structures": list(structures), "template_id": registered.template_id,
        "n_train": len(train_ids), "n_test": len(test_ids), "test_ids": test_ids,
        "n_vertices": {s: int(sl.stop - sl.start) for s, sl in slices.items()},
        "params": _params_dict(params),
        "gpa": {"scaling": params.gpa_scaling, "n_iter": int(gpa.n_iter), "converged": bool(gpa.converged)},
        "cca": None if correlations is None else {"structures": list(structures), "matrix": correlations.tolist(),
                                                   "variance": params.cca_variance, "reg": params.cca_reg},
        "models": report_models,
        "timings_s": timings,
    }
    return SSMAnalysis(params, structures, slices, faces, train_ids, test_ids, aligned_train, aligned_test,
                       transforms, correlations, models, reconstructions, report, timings)


def ssm_report(registered: RegisteredSet, params: SSMParams | dict | None = None, dataset=None) -> dict:
    """The JSON-able report of :func:`analyse` (what ``ssm.json`` holds)."""
    return analyse(registered, params, dataset).report


def _params_dict(params: SSMParams) -> dict:
    from dataclasses import asdict

    d = asdict(params)
    d["models"] = [{"method": m.method, "scheme": m.scheme} for m in params.models]
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


def key_metrics(report: dict) -> dict[str, float]:
    """Flat scalar summary per model key (for hparams / sweeps): n_modes, compactness, fit
    generalisation (mm), specificity at kept (mm), mean Dice."""
    out = {}
    for key, m in report["models"].items():
        vals = {"n_modes": m.get("n_modes"), "compactness": m.get("compactness_at_kept"),
                "generalisation_mm": m.get("fit", {}).get("generalisation_mm"),
                "specificity_mm": m.get("specificity_at_kept_mm"),
                "dice": m.get("fit", {}).get("dice", {}).get("mean")}
        for name, v in vals.items():
            if v is not None and np.isfinite(v):
                out[f"{key}/{name}"] = float(v)
    return out
