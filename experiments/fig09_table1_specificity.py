"""Fig. 9 and Table 1: specificity of the PCA and RPCA PDMs per correspondence method.

``S(m)``: random instances with ``b_k ~ U(-3 sqrt(lambda_k), 3 sqrt(lambda_k))``, mean vertex
distance (mm) to the nearest training shape. Table 1: 500 instances (quick: 100) at the modes
kept for 98 % variance, as in the paper; the curve: 200 instances (quick: 50) at m = 1..5 and
six log-spaced mode counts up to c (every m, as the paper plots, costs ~20 s per m and model
for 20K-vertex knees on one core).

    python experiments/fig09_table1_specificity.py [--data-root D] [--runs ...] [--quick]
"""

from __future__ import annotations

import numpy as np

try:
    from experiments import common as C
except ImportError:
    import common as C

from kneefm.ssm import specificity


def mode_grid(c: int, quick: bool) -> np.ndarray:
    """Mode counts of the curve: 1..5 and log-spaced ones up to c (6 of them; 3 in quick mode)."""
    if c <= 5:
        return np.arange(1, c + 1)
    return np.unique(np.concatenate([np.arange(1, 6), np.geomspace(5, c, 3 if quick else 6).round().astype(int)]))


def main(argv=None):
    args = C.finish_args(C.parser("fig09_table1_specificity", __doc__).parse_args(argv))
    runs = C.resolve_runs(args)
    n_curve = 50 if args.quick else 200         # the curve (cost: ~S * N * n per mode count)
    n_samples = 100 if args.quick else 500      # Table 1, at the 98 % model, as in the paper
    plt = C.plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    curves, table = [], {}
    for j, ssm in enumerate(("pca", "rpca")):
        for method, path in runs.items():
            models, gpa, _ = C.shape_models(str(path), ssm)
            model = models["all"]
            ms = mode_grid(model.n_modes, args.quick)
            res = specificity(model, gpa.aligned, n_modes=ms, n_samples=n_curve, rng=0)
            final = specificity(model, gpa.aligned, n_modes=[model.n_modes], n_samples=n_samples, rng=1)
            axes[j].plot(res["n_modes"], res["specificity"], "-o", ms=3, label=C.METHOD_LABELS.get(method, method))
            for m, s, sd in zip(res["n_modes"], res["specificity"], res["std"]):
                curves.append({"ssm": ssm, "method": method, "n_modes": int(m), "specificity_mm": float(s),
                               "sd_mm": float(sd)})
            table.setdefault(method, {"method": C.METHOD_LABELS.get(method, method)})[ssm.upper()] = \
                float(final["specificity"][0])
        axes[j].set_title(f"{ssm.upper()} PDM ({n_curve} samples per point)")
        axes[j].set_xlabel("number of modes")
        axes[j].set_ylabel("specificity (mm)")
        axes[j].legend()
    C.save_figure(fig, args.out, "fig09_specificity")
    C.write_table(args.out, "fig09_specificity", curves, "Specificity vs modes")
    C.write_table(args.out, "table1_specificity", list(table.values()),
                  "Table 1: specificity (mm) at the modes for 98 % variance")


if __name__ == "__main__":
    main()
