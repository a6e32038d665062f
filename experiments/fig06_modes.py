"""Fig. 6: the first two modes of the multi-structure PDM (PCA), mean -+ 1 sd.

Each panel shows the instance ``mean + k sqrt(lambda_m) e_m`` (k = -1, 0, +1) coloured by the
per-vertex distance (mm) from the mean shape, as a point cloud seen from the front (x-z plane)
of the model frame. The table gives, per mode and structure, the mean and max displacement at 1 sd.

    python experiments/fig06_modes.py [--data-root D] [--runs icp=path] [--quick]
"""

from __future__ import annotations

import numpy as np

try:
    from experiments import common as C
except ImportError:
    import common as C


def mode_instances(model, n_modes: int = 2, k=(-1.0, 0.0, 1.0)) -> np.ndarray:
    """Instances ``mean + k sqrt(lambda_m) e_m``. Shapes: -> (n_modes, len(k), n, 3)."""
    c = min(n_modes, model.n_modes)
    out = np.empty((c, len(k), model.n_points, 3))
    for m in range(c):
        for j, kk in enumerate(k):
            b = np.zeros(m + 1)
            b[m] = kk * np.sqrt(model.eigenvalues[m])
            out[m, j] = model.instance(b)
    return out


def main(argv=None):
    args = C.finish_args(C.parser("fig06_modes", __doc__).parse_args(argv))
    runs = C.resolve_runs(args)
    method = C.pick_method(runs)
    model = C.shape_models(str(runs[method]))[0]["all"]
    inst = mode_instances(model)
    mean = model.mean.reshape(-1, 3)
    plt = C.plt()
    fig, axes = plt.subplots(inst.shape[0], 3, figsize=(11, 4 * inst.shape[0]), squeeze=False)
    rows = []
    for m in range(inst.shape[0]):
        for j, k in enumerate((-1, 0, 1)):
            d = np.linalg.norm(inst[m, j] - mean, axis=1)
            ax = axes[m, j]
            sc = ax.scatter(inst[m, j, :, 0], inst[m, j, :, 2], c=d, s=0.5, cmap="jet", vmin=0,
                            vmax=max(np.linalg.norm(inst[m, 2] - mean, axis=1).max(), 1e-6))
            ax.set_aspect("equal")
            ax.set_title(f"mode {m + 1}, b = {k:+d} sd")
            ax.axis("off")
        fig.colorbar(sc, ax=axes[m].tolist(), label="distance from mean (mm)", shrink=0.8)
        for s, sl in model.slices.items():
            d = np.linalg.norm(inst[m, 2, sl] - mean[sl], axis=1)
            rows.append({"method": method, "mode": m + 1, "structure": s,
                         "explained_variance": float(model.explained_variance_ratio[m]),
                         "mean_displacement_mm": float(d.mean()), "max_displacement_mm": float(d.max())})
    C.save_figure(fig, args.out, "fig06_modes")
    C.write_table(args.out, "fig06_modes", rows, f"Displacement at +1 sd ({C.METHOD_LABELS.get(method, method)} PDM)")


if __name__ == "__main__":
    main()
