"""Figure of the synthetic knee phantom: labelled slices and 3D surfaces of a few subjects.

    python experiments/phantom_figure.py [--out docs/phantom.png] [--subjects 4] [--seed 0]

Rows: sagittal slice through the medial condyle, sagittal slice through the lateral condyle,
coronal slice through the condyles, and a 3D view (marching cubes of each structure). Slice
positions come from the ground-truth map of canonical landmarks, so the same anatomical plane
is shown for every subject despite its pose. Runs headless (matplotlib Agg).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import nibabel as nib  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402
from skimage.measure import marching_cubes  # noqa: E402

from kneefm.data.phantom import PhantomGroundTruth, generate_phantom  # noqa: E402
from kneefm.structures import DEFAULT_LABELS  # noqa: E402

COLOURS = {"FB": "#e8d7b0", "FC": "#d62728", "TB": "#9ecae1", "TCM": "#2ca02c", "TCL": "#9467bd"}
LANDMARKS = {"medial condyle (sagittal)": (0, (-22.0, -8.0, 10.0)),
             "lateral condyle (sagittal)": (0, (22.0, -7.0, 10.0)),
             "condyles (coronal)": (1, (0.0, -10.0, 0.0))}


def _cmap() -> ListedColormap:
    by_value = {v: COLOURS[n] for n, v in DEFAULT_LABELS.items()}
    return ListedColormap(["black"] + [by_value[v] for v in range(1, 6)])


def _slice(labels, affine, axis, world_point):
    vox = np.linalg.solve(affine[:3, :3], np.asarray(world_point) - affine[:3, 3])
    i = int(np.clip(round(vox[axis]), 0, labels.shape[axis] - 1))
    img = np.take(labels, i, axis=axis)  # remaining axes in order (a, b)
    spacing = np.delete(np.diag(affine)[:3], axis)
    return img.T, spacing  # rows = last remaining axis (z)


def _surface_3d(ax, labels, affine, title):
    spacing = np.diag(affine)[:3]
    for name, value in DEFAULT_LABELS.items():
        mask = labels == value
        if not mask.any():
            continue
        verts, faces, _, _ = marching_cubes(mask.astype(np.float32), 0.5, spacing=tuple(spacing), step_size=2)
        poly = Poly3DCollection(verts[faces], facecolor=COLOURS[name], edgecolor="none", alpha=1.0)
        poly.set_facecolor(_shade(verts, faces, COLOURS[name]))
        ax.add_collection3d(poly)
    nz = np.argwhere(labels > 0)
    lo, hi = nz.min(0) * spacing, nz.max(0) * spacing
    ax.set_xlim(lo[0], hi[0]), ax.set_ylim(lo[1], hi[1]), ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(hi - lo, zoom=1.25)
    ax.view_init(elev=12, azim=125)  # camera anterior (+y) and medial (-x) of a right knee
    ax.set_axis_off()
    ax.set_title(title, fontsize=9)


def _shade(verts, faces, colour):
    tri = verts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    light = np.array([-0.4, -0.7, 0.6])
    light /= np.linalg.norm(light)
    k = 0.45 + 0.55 * np.abs(n @ light)
    rgb = np.array(matplotlib.colors.to_rgb(colour))
    return np.clip(k[:, None] * rgb[None], 0, 1)


def make_figure(root: Path, out: Path, n_subjects: int) -> Path:
    gt = PhantomGroundTruth(root)
    ids = list(gt.subject_ids[:n_subjects])
    kinds = {s: m["pathology_kind"] for s, m in gt.meta["subjects"].items()}
    fig = plt.figure(figsize=(3.2 * len(ids), 3.0 * (len(LANDMARKS) + 1)))
    cmap = _cmap()
    for col, sid in enumerate(ids):
        img = nib.load(str(root / "images" / f"{sid}.nii.gz"))
        labels, affine = np.asarray(img.dataobj), img.affine
        for row, (title, (axis, q)) in enumerate(LANDMARKS.items()):
            ax = fig.add_subplot(len(LANDMARKS) + 1, len(ids), row * len(ids) + col + 1)
            world = gt.from_canonical(np.array([q]), sid)[0]
            sl, spacing = _slice(labels, affine, axis, world)
            ax.imshow(sl, origin="lower", cmap=cmap, vmin=0, vmax=5, interpolation="nearest",
                      aspect=spacing[1] / spacing[0])
            ax.set_xticks([]), ax.set_yticks([])
            head = f"{sid} ({kinds[sid] or 'healthy'})\n" if row == 0 else ""
            ax.set_title(head + title, fontsize=8)
        ax3 = fig.add_subplot(len(LANDMARKS) + 1, len(ids), len(LANDMARKS) * len(ids) + col + 1, projection="3d")
        _surface_3d(ax3, labels, affine, f"{sid}: 3D (anterior-medial view)")
    handles = [matplotlib.patches.Patch(color=c, label=n) for n, c in COLOURS.items()]
    fig.legend(handles=handles, loc="lower center", ncol=5, fontsize=9)
    fig.suptitle("kneefm synthetic knee phantom (right knee; sagittal: anterior right, superior up)", fontsize=11)
    fig.tight_layout(rect=(0, 0.03, 1, 0.97))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv=None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "phantom.png")
    parser.add_argument("--root", type=Path, default=None, help="phantom folder (default: a temporary one)")
    parser.add_argument("--subjects", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        root = args.root or Path(tmp)
        # pathology_fraction 0.25 of 8 subjects: 2 pathological, so healthy and OA knees appear
        generate_phantom(root, n_subjects=max(args.subjects, 8), seed=args.seed, autoseg=False)
        return make_figure(root, args.out, args.subjects)


if __name__ == "__main__":
    print(main())
