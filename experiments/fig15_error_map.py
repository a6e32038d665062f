"""Fig. 15: spatial distribution of the prediction error of each cartilage on the mean shape.

Per test subject, the missing cartilage is predicted from the other four (as in Fig. 14); the
per-vertex distance (mm) between prediction and the subject's registered points is averaged
over the subjects and painted on the model's mean shape. The posterior RMS uncertainty (PPCA
noise) is shown beside it: where the model itself expects large errors.

    python experiments/fig15_error_map.py [--data-root D] [--runs ...] [--quick]
"""

from __future__ import annotations

import numpy as np

try:
    from experiments import common as C
    from experiments.fig13_regularisation_sweep import model_for, predict_case
except ImportError:
    import common as C
    from fig13_regularisation_sweep import model_for, predict_case

from kneefm.progress import progress


def error_maps(models: dict, pts: np.ndarray, idx, weight: float) -> dict[str, dict[str, np.ndarray]]:
    """{cartilage: {"error": (n_S,) mean over subjects, "posterior_std": (n_S,)}}."""
    out = {}
    for missing in C.CARTILAGES:
        model = model_for(models, missing)
        errs = [predict_case(model, pts[i], missing, weight)["vertex_errors"] for i in idx]
        std = [predict_case(model, pts[i], missing, None)["prediction"].vertex_std[model.slices[missing]] for i in idx]
        out[missing] = {"error": np.mean(errs, 0), "posterior_std": np.mean(std, 0)}
    return out


def main(argv=None):
    p = C.parser("fig15_error_map", __doc__)
    C.add_prediction_args(p)
    args = C.finish_args(p.parse_args(argv))
    runs, method, reg, pts = C.method_run(args)
    models = C.shape_models(str(runs[method]), "pca", args.scheme)[0]
    idx = list(progress(C.test_indices(reg, args.n_test), "fig15"))
    maps = error_maps(models, pts, idx, args.reg_weight)
    plt = C.plt()
    fig, axes = plt.subplots(2, 3, figsize=(14, 7))
    rows = []
    for k, s in enumerate(C.CARTILAGES):
        model = model_for(models, s)
        mean = model.mean.reshape(-1, 3)[model.slices[s]]
        for j, key in enumerate(("error", "posterior_std")):
            ax = axes[j, k]
            sc = ax.scatter(mean[:, 0], mean[:, 1], c=maps[s][key], s=2, cmap="jet")
            ax.set_aspect("equal")
            ax.set_title(f"{s}: {'mean error' if key == 'error' else 'posterior sd'} (mm)")
            ax.axis("off")
            fig.colorbar(sc, ax=ax, shrink=0.8)
        e = maps[s]["error"]
        rows.append({"structure": s, "mean_error_mm": float(e.mean()), "p90_error_mm": float(np.percentile(e, 90)),
                     "max_error_mm": float(e.max()),
                     "corr(error, posterior sd)": float(np.corrcoef(e, maps[s]["posterior_std"])[0, 1])})
    C.save_figure(fig, args.out, "fig15_error_map")
    C.write_table(args.out, "fig15_error_map", rows,
                  f"Fig. 15: per-vertex prediction error over {len(idx)} test subjects (PCA, {args.scheme})")


if __name__ == "__main__":
    main()
