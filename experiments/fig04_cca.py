"""Fig. 4: mean canonical correlations between the five knee structures (the SOMOS weights).

Per structure, PCA scores keeping 95 % of its variance (joint GPA of the training shapes); CCA
between every pair; the weight is the mean canonical correlation. With few subjects the raw
correlations inflate towards 1 (p + q close to N), so a ridge-regularised CCA (r = 0.5) is shown
beside the raw one.

    python experiments/fig04_cca.py [--data-root D] [--runs icp=path/registered.npz] [--quick]
"""

from __future__ import annotations

import numpy as np

try:
    from experiments import common as C
except ImportError:  # run as a script
    import common as C

from kneefm.ssm import structure_correlations


def cca_matrices(shapes: np.ndarray, slices: dict, regs=(0.0, 0.5)) -> dict[float, np.ndarray]:
    """{r: (m, m) mean canonical correlation matrix} for aligned shapes (N, n, 3)."""
    return {r: structure_correlations(shapes, slices, 0.95, r) for r in regs}


def main(argv=None):
    args = C.finish_args(C.parser("fig04_cca", __doc__).parse_args(argv))
    runs = C.resolve_runs(args)
    plt = C.plt()
    rows = []
    fig, axes = plt.subplots(len(runs), 2, figsize=(8, 3.6 * len(runs)), squeeze=False)
    for i, (method, path) in enumerate(runs.items()):
        _, gpa, reg = C.shape_models(str(path))
        slices = reg.slices()
        names = list(slices)
        for j, (r, w) in enumerate(cca_matrices(gpa.aligned, slices).items()):
            ax = axes[i, j]
            ax.imshow(w, vmin=0, vmax=1, cmap="viridis")
            for a in range(len(names)):
                for b in range(len(names)):
                    ax.text(b, a, f"{w[a, b]:.2f}", ha="center", va="center", color="w" if w[a, b] < 0.6 else "k",
                            fontsize=8)
            ax.set_xticks(range(len(names)), names)
            ax.set_yticks(range(len(names)), names)
            ax.set_title(f"{C.METHOD_LABELS.get(method, method)}, CCA reg={r}")
            for a in range(len(names)):
                for b in range(a + 1, len(names)):
                    rows.append({"method": method, "cca_reg": r, "pair": f"{names[a]}-{names[b]}",
                                 "mean_canonical_correlation": float(w[a, b])})
    C.save_figure(fig, args.out, "fig04_cca")
    C.write_table(args.out, "fig04_cca", rows, "Mean canonical correlation between structures")


if __name__ == "__main__":
    main()
