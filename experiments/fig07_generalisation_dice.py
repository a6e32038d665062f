"""Fig. 7: generalisation — Dice of the reconstructed test shapes per correspondence method.

For every test subject: its registered shape (all five structures, from the method's
``registered.npz``) is rigidly aligned to the PDM mean, reconstructed exactly with all kept
modes (Eq. 11), moved back, voxelised on the subject's grid per structure and compared with
the ground-truth label map (Dice; also the mean vertex distance to the registered points).
Row "registered": the registered template surfaces themselves (no model), an upper bound set
by the correspondence and the template mesh.

    python experiments/fig07_generalisation_dice.py [--data-root D] [--runs ...] [--quick] [--n-test K]
"""

from __future__ import annotations

import numpy as np

try:
    from experiments import common as C
except ImportError:
    import common as C

from kneefm.applications import mesh_scores
from kneefm.progress import progress


def reconstruction_scores(model, points: np.ndarray, gt_labels: np.ndarray, affine: np.ndarray,
                          labels: dict) -> list[dict]:
    """Per structure: Dice / HD of the voxelised exact reconstruction, vertex distance (mm)."""
    rec = C.reconstruct(model, points)
    out = []
    for s, sl in model.slices.items():
        sc = mesh_scores(rec[sl], model.faces[s], gt_labels == labels[s], affine, name=s)
        out.append({"structure": s, "dice": sc["dice"], "hausdorff": sc["hausdorff"],
                    "vertex_mm": float(np.linalg.norm(rec[sl] - points[sl], axis=1).mean())})
    return out


def main(argv=None):
    args = C.finish_args(C.parser("fig07_generalisation_dice", __doc__).parse_args(argv))
    runs = C.resolve_runs(args)
    ds = C.load_dataset(args.data_root)
    rows = []
    for method, path in runs.items():
        reg = C.load_registered(str(path))
        idx = C.test_indices(reg, args.n_test)
        pts, _ = reg.stack()
        for i in progress(idx, f"fig07 {method} registered"):      # the registered surfaces themselves
            lm = ds.read(reg.subject_ids[i])
            for s, sl in reg.slices().items():
                sc = mesh_scores(pts[i, sl], reg.faces[s], lm.labels == ds.labels[s], lm.affine, name=s)
                rows.append({"method": method, "ssm": "registered", "subject": reg.subject_ids[i], "structure": s,
                             "dice": sc["dice"], "hausdorff": sc["hausdorff"], "vertex_mm": 0.0})
        for ssm in ("pca", "rpca"):
            model = C.shape_models(str(path), ssm)[0]["all"]
            for i in progress(idx, f"fig07 {method} {ssm}"):
                lm = ds.read(reg.subject_ids[i])
                for r in reconstruction_scores(model, pts[i], lm.labels, lm.affine, ds.labels):
                    rows.append({"method": method, "ssm": ssm, "subject": reg.subject_ids[i], **r})
    C.write_table(args.out, "fig07_per_subject", rows)
    summary = []
    for method in runs:
        for ssm in ("registered", "pca", "rpca"):
            sel = [r for r in rows if r["method"] == method and r["ssm"] == ssm]
            row = {"method": C.METHOD_LABELS.get(method, method), "ssm": ssm.upper()}
            for s in C.STRUCTURES:
                row[s] = C.mean_sd([r["dice"] for r in sel if r["structure"] == s])
            row["vertex_mm"] = C.mean_sd([r["vertex_mm"] for r in sel])
            summary.append(row)
    C.write_table(args.out, "fig07_dice", summary, "Fig. 7: Dice of exact reconstructions (mean ± sd)")
    plt = C.plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), sharey=True)
    width = 0.8 / max(len(runs), 1)
    for j, ssm in enumerate(("pca", "rpca")):
        for k, method in enumerate(runs):
            vals = [np.mean([r["dice"] for r in rows if r["method"] == method and r["ssm"] == ssm
                             and r["structure"] == s]) for s in C.STRUCTURES]
            axes[j].bar(np.arange(5) + k * width, vals, width, label=C.METHOD_LABELS.get(method, method))
        axes[j].set_xticks(np.arange(5) + 0.4 - width / 2, C.STRUCTURES)
        axes[j].set_title(f"{ssm.upper()} PDM")
        axes[j].set_ylabel("Dice")
        axes[j].set_ylim(0, 1)
        axes[j].legend(fontsize=8)
    C.save_figure(fig, args.out, "fig07_dice")


if __name__ == "__main__":
    main()
