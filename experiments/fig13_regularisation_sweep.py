"""Fig. 13: missing-structure prediction vs the regularisation weight w (paper 4.3).

For each cartilage (FC, TCM, TCL) and each selected test subject: the subject's registered
shape on the other four structures (``registered.npz``), pose + shape fit of the SOMOS model of
the missing structure (CCA-weighted, the paper's choice; ``--scheme pdm`` for the joint PDM),
PCA and RPCA, regularised MAP fit for each w (mm^2; w = 0 is the exact fit) and the posterior
shape model with the probabilistic-PCA noise variance (a w chosen from the data, not tuned).
The predicted structure is voxelised on the subject's grid: Dice and Hausdorff vs the ground
truth mask. Subjects: evenly spaced over the ranking by exact-fit error (easy to hard), as in
the paper.

    python experiments/fig13_regularisation_sweep.py [--data-root D] [--runs ...] [--method icp]
        [--scheme somos] [--quick] [--n-test K]
"""

from __future__ import annotations

import numpy as np

try:
    from experiments import common as C
except ImportError:
    import common as C

from kneefm.applications import mesh_scores, predict_missing, predict_missing_posterior
from kneefm.errors import KneeFMError
from kneefm.progress import progress

WEIGHTS = (0.0, 1e-10, 1e-2, 1.0, 1e2, 1e3, 1e4, 1e5, 1e6)
WEIGHTS_QUICK = (0.0, 1.0, 1e2, 1e4, 1e6)


def model_for(models: dict, missing: str):
    """The SOMOS / independent model of the missing structure, or the PDM."""
    return models.get(missing, models.get("all"))


def predict_case(model, points: np.ndarray, missing: str, weight: float | None, gt_labels=None,
                 affine=None, labels=None, form: str = "map") -> dict:
    """Predict ``missing`` from the other structures; ``weight=None``: posterior with PPCA noise;
    ``form="paper"``: Eq. 13 as printed (``w / g(b)``).

    Returns per-vertex errors (mm) against the registered points of the missing structure and,
    if a ground-truth label map is given, Dice / HD of the voxelised prediction.
    """
    observed = [s for s in model.structures if s != missing]
    if weight is None:
        pred = predict_missing_posterior(model, points, observed, C.ppca_noise(model))
    else:
        pred = predict_missing(model, points, observed, weight, form)
    sl = model.slices[missing]
    out = {"vertex_errors": np.linalg.norm(pred.points[sl] - points[sl], axis=1), "prediction": pred}
    if gt_labels is not None:
        out.update(mesh_scores(pred.points[sl], model.faces[missing], gt_labels == labels[missing], affine, missing))
    return out


def ranked_subjects(models: dict, pts: np.ndarray, idx: np.ndarray, n: int | None) -> np.ndarray:
    """Test subjects sorted by the exact-fit error of FC prediction, ``n`` evenly spread (easy to hard)."""
    if n is None or n >= len(idx):
        return idx
    err = [predict_case(model_for(models, "FC"), pts[i], "FC", 0.0)["vertex_errors"].mean() for i in idx]
    order = idx[np.argsort(err)]
    return order[np.linspace(0, len(order) - 1, n).round().astype(int)]


def main(argv=None):
    p = C.parser("fig13_regularisation_sweep", __doc__)
    C.add_prediction_args(p, reg_weight=False)
    args = C.finish_args(p.parse_args(argv))
    runs, method, reg, pts = C.method_run(args)
    ds = C.load_dataset(args.data_root)
    weights = WEIGHTS_QUICK if args.quick else WEIGHTS
    n = args.n_test if args.n_test is not None else 10
    rows = []
    for ssm in ("pca", "rpca"):
        models = C.shape_models(str(runs[method]), ssm, args.scheme)[0]
        chosen = ranked_subjects(models, pts, np.flatnonzero(reg.split == "test"), n)
        for i in progress(chosen, f"fig13 {ssm}"):
            lm = ds.read(reg.subject_ids[i])
            for missing in C.CARTILAGES:
                model = model_for(models, missing)
                for w in list(weights) + [None]:
                    r = predict_case(model, pts[i], missing, w, lm.labels, lm.affine, ds.labels)
                    rows.append({"ssm": ssm, "subject": reg.subject_ids[i], "missing": missing,
                                 "w": "posterior" if w is None else w,
                                 "noise_var": C.ppca_noise(model) if w is None else w,
                                 "dice": r["dice"], "hausdorff": r["hausdorff"],
                                 "vertex_mm": float(r["vertex_errors"].mean())})
                try:     # the paper's printed form with its w = 1e-10 (overflows for many large modes)
                    r = predict_case(model, pts[i], missing, 1e-10, lm.labels, lm.affine, ds.labels, form="paper")
                    rows.append({"ssm": ssm, "subject": reg.subject_ids[i], "missing": missing, "w": "paper 1e-10",
                                 "noise_var": float("nan"), "dice": r["dice"], "hausdorff": r["hausdorff"],
                                 "vertex_mm": float(r["vertex_errors"].mean())})
                except KneeFMError as exc:
                    C.log.warning("paper form skipped: %s", exc)
    C.write_table(args.out, "fig13_per_subject", rows)
    summary = []
    for ssm in ("pca", "rpca"):
        for missing in C.CARTILAGES:
            for w in list(weights) + ["posterior", "paper 1e-10"]:
                sel = [r for r in rows if r["ssm"] == ssm and r["missing"] == missing and r["w"] == w]
                if not sel:
                    continue
                summary.append({"ssm": ssm, "missing": missing, "w": w,
                                "noise_var": float(np.mean([r["noise_var"] for r in sel])),
                                "dice": C.mean_sd([r["dice"] for r in sel]),
                                "hausdorff": C.mean_sd([r["hausdorff"] for r in sel]),
                                "vertex_mm": C.mean_sd([r["vertex_mm"] for r in sel])})
    C.write_table(args.out, "fig13_sweep", summary,
                  f"Fig. 13: missing-structure prediction vs w ({C.METHOD_LABELS.get(method, method)}, {args.scheme})")
    plt = C.plt()
    fig, axes = plt.subplots(2, 6, figsize=(22, 7))
    xs = np.array([max(w, 1e-12) for w in weights])
    for a, ssm in enumerate(("pca", "rpca")):
        for b, missing in enumerate(C.CARTILAGES):
            for c, metric in enumerate(("dice", "hausdorff")):
                ax = axes[a, 2 * b + c]
                vals = [[r[metric] for r in rows if r["ssm"] == ssm and r["missing"] == missing and r["w"] == w]
                        for w in weights]
                mu = np.array([np.mean(v) for v in vals])
                sd = np.array([np.std(v) for v in vals])
                ax.semilogx(xs, mu, "b-o", ms=3)
                ax.fill_between(xs, mu - sd, mu + sd, color="c", alpha=0.3)
                post = [r for r in rows if r["ssm"] == ssm and r["missing"] == missing and r["w"] == "posterior"]
                if post:
                    ax.axhline(np.mean([r[metric] for r in post]), color="r", ls="--", lw=1, label="posterior (PPCA)")
                ax.set_title(f"{ssm.upper()} {missing}: {metric}", fontsize=9)
                ax.set_xlabel("w (mm², 0 plotted at 1e-12)")
        axes[0, 0].legend(fontsize=7)
    C.save_figure(fig, args.out, "fig13_sweep")


if __name__ == "__main__":
    main()
