"""Fig. 8: compactness of the PCA and RPCA PDMs per correspondence method.

Explained variance of each mode and the cumulative ``C(m)`` (fraction of the training data's
total variance). Table: modes kept for 98 %, first-mode share.

    python experiments/fig08_compactness.py [--data-root D] [--runs ...] [--quick]
"""

from __future__ import annotations

import numpy as np

try:
    from experiments import common as C
except ImportError:
    import common as C

from kneefm.ssm import compactness


def main(argv=None):
    args = C.finish_args(C.parser("fig08_compactness", __doc__).parse_args(argv))
    runs = C.resolve_runs(args)
    plt = C.plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    rows = []
    for j, ssm in enumerate(("pca", "rpca")):
        for method, path in runs.items():
            model = C.shape_models(str(path), ssm)[0]["all"]
            cum = compactness(model)
            x = np.arange(1, len(cum) + 1)
            axes[j].plot(x, cum, "-o", ms=3, label=C.METHOD_LABELS.get(method, method))
            axes[j].bar(x, model.explained_variance_ratio, alpha=0.3)
            rows.append({"ssm": ssm, "method": method, "n_modes_98": model.n_modes,
                         "first_mode_share": float(model.explained_variance_ratio[0]),
                         "C(1)": float(cum[0]), "C(5)": float(cum[min(4, len(cum) - 1)]),
                         "C(all kept)": float(cum[-1])})
        axes[j].set_title(f"{ssm.upper()} PDM")
        axes[j].set_xlabel("number of modes")
        axes[j].set_ylabel("explained / cumulative variance")
        axes[j].legend()
    C.save_figure(fig, args.out, "fig08_compactness")
    C.write_table(args.out, "fig08_compactness", rows, "Compactness")


if __name__ == "__main__":
    main()
