"""Correspondences and the scan's pose: the same knees written on other grids, registered again.

The reliability issue measured, on the phantom (template fixed, 6 subjects, ``method=icp``, mean
error against the true correspondence), that the result moved with how the same anatomy is
gridded: baseline 3.62 mm; the same voxels with the affine rotated by 20° 4.25 mm; a mirrored grid
4.17 mm; anisotropic + oblique resampling 4.78 mm. This script repeats that measurement end to end,
through label-map files, meshing, anchors and matching, as a run does. Each non-template subject's
label map is written again as

* ``rotated``: the same voxels, the affine turned by ``--degrees`` (20) about a fixed axis through
  the image centre: the world moves, and the true correspondence moves with it;
* ``mirrored``: the voxel array flipped along its first axis, the affine compensating: the same
  world on a mirrored grid;
* ``oblique``: resampled (nearest label) onto a 0.5 x 0.8 x 1.0 mm grid turned by 15°: the same
  world, other voxels (the meshes change by up to about a voxel);

and every method in ``--methods`` maps the template (from the unchanged folder) to each version.
Reported per variant and method: mean error (mm) over every template vertex of every subject, and
the drift: mean distance (mm) between a subject's registered points and those on its original
scan, with the rotation undone (a correspondence that follows the scan has a drift of 0 for
``rotated``, and as small as the meshes' own change for the other two).

    python experiments/scan_pose.py                                  # 7-subject phantom, icp and icp-scanner, FC and TB
    python experiments/scan_pose.py --methods icp fm_optimization --structures FB TB FC TCM TCL

Writes ``results.md`` (printed too) into ``--out`` (default ``experiments/outputs/scan_pose/``);
label maps and shapes go under ``--workdir`` (default ``data/scan_pose``).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from kneefm.linalg import axis_angle_rotation  # noqa: E402

LABELS = {"FB": 1, "FC": 2, "TB": 3, "TCM": 4, "TCL": 5}
VARIANTS = ("original", "rotated", "mirrored", "oblique")
#: name -> (matcher name, matcher params)
METHODS = {
    "icp": ("icp", {}),
    "icp-scanner": ("icp", {"align_frame": "scanner"}),
    "fm_procrustes": ("fm_procrustes", {}),
    "fm_optimization": ("fm_optimization", {}),
    "fm_optimization-scanner": ("fm_optimization", {"align_frame": "scanner"}),
}


def rotation(axis, degrees: float) -> np.ndarray:
    """(3, 3) rotation by ``degrees`` about ``axis``."""
    return axis_angle_rotation(axis, np.deg2rad(degrees))


def about(R: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """4×4 rotation ``R`` about the point ``centre``."""
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R, centre - R @ centre
    return M


def mirrored_grid(labels: np.ndarray, affine: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The array flipped along axis 0 with the affine that keeps every voxel's world position."""
    flip = np.eye(4)
    flip[0, 0], flip[0, 3] = -1.0, labels.shape[0] - 1
    return labels[::-1].copy(), affine @ flip


def oblique_resample(labels: np.ndarray, affine: np.ndarray, spacing=(0.5, 0.8, 1.0), degrees: float = 15.0
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-label resampling onto a grid of ``spacing`` mm turned by ``degrees`` about the image
    centre, covering the old image: ``(labels, affine)``."""
    from scipy.ndimage import map_coordinates

    shape = np.asarray(labels.shape)
    corners = np.array([[i, j, k] for i in (0, shape[0] - 1) for j in (0, shape[1] - 1) for k in (0, shape[2] - 1)])
    world = corners @ affine[:3, :3].T + affine[:3, 3]
    centre = world.mean(0)
    R = rotation([0.3, 1.0, 0.5], degrees)
    local = (world - centre) @ R                    # the old corners in the new grid's axes
    lo, hi = local.min(0), local.max(0)
    new_shape = np.ceil((hi - lo) / spacing).astype(int) + 1
    new_affine = np.eye(4)
    new_affine[:3, :3] = R @ np.diag(spacing)
    new_affine[:3, 3] = centre + R @ lo
    grid = np.stack(np.meshgrid(*[np.arange(n) for n in new_shape], indexing="ij"), -1).reshape(-1, 3)
    to_old = np.linalg.inv(affine) @ new_affine
    idx = grid @ to_old[:3, :3].T + to_old[:3, 3]
    out = map_coordinates(labels, idx.T, order=0, mode="constant", cval=0).reshape(tuple(new_shape))
    return out.astype(np.uint8), new_affine


def write_variants(root: Path, work: Path, subjects: list[str], degrees: float) -> dict[str, dict[str, np.ndarray]]:
    """One label-map folder per variant under ``work`` (kept for reruns); returns the world motion
    ``{variant: {subject: (4, 4)}}`` of each re-written subject (the identity but for ``rotated``)."""
    from kneefm.data.io import read_label_map, write_label_map

    motions: dict[str, dict[str, np.ndarray]] = {v: {} for v in VARIANTS}
    for variant in VARIANTS:
        folder = work / variant
        done = (folder / "done").exists()
        if not done:
            shutil.rmtree(folder, ignore_errors=True)
            (folder / "images").mkdir(parents=True)
            shutil.copy(root / "split.json", folder / "split.json")
        for sid in subjects:
            lm = read_label_map(next((root / "images").glob(f"{sid}.*")))
            labels, affine = np.asarray(lm.labels), np.asarray(lm.affine, float)
            M = np.eye(4)
            if variant == "rotated":
                centre = affine[:3, :3] @ (np.asarray(labels.shape) - 1) / 2 + affine[:3, 3]
                M = about(rotation([1.0, 0.4, -0.7], degrees), centre)
                affine = M @ affine
            elif variant == "mirrored":
                labels, affine = mirrored_grid(labels, affine)
            elif variant == "oblique":
                labels, affine = oblique_resample(labels, affine)
            motions[variant][sid] = M
            if not done:
                write_label_map(folder / "images" / f"{sid}.nii.gz", labels, affine)
        (folder / "done").write_text("")
    return motions


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="experiments/scan_pose.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n-subjects", type=int, default=7)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--degrees", type=float, default=20.0)
    p.add_argument("--structures", nargs="*", default=["TB", "FC", "TCM"])
    p.add_argument("--methods", nargs="*", default=["icp", "icp-scanner"], choices=list(METHODS))
    p.add_argument("--workdir", default=str(ROOT / "data" / "scan_pose"))
    p.add_argument("--out", default=str(ROOT / "experiments" / "outputs" / "scan_pose"))
    p.add_argument("--n-jobs", type=int, default=2)
    p.add_argument("--descriptor", default="shot", help="descriptor of the functional-map methods (shot | wks | hks)")
    args = p.parse_args(argv)

    from kneefm.correspondence.matchers import get_matcher, matcher_class
    from kneefm.data.folder import LabelMapFolder
    from kneefm.data.phantom import PhantomConfig, PhantomGroundTruth, generate_phantom
    from kneefm.descriptors.registry import compute_descriptor
    from kneefm.geometry.pipeline import ShapeParams, prepare_shapes

    work = Path(args.workdir)
    root = work / f"phantom_n{args.n_subjects}_seed{args.seed}"
    generate_phantom(root, PhantomConfig(n_subjects=args.n_subjects, seed=args.seed, autoseg=False))
    base = LabelMapFolder(root=str(root), labels=LABELS, seed=args.seed)
    template_id, subjects = base.ids[0], base.ids[1:]
    motions = write_variants(root, work / f"variants_n{args.n_subjects}_seed{args.seed}_{args.degrees:g}deg",
                             base.ids, args.degrees)
    gt = PhantomGroundTruth(root)
    params = ShapeParams()
    cache = work / "cache"
    t0 = time.time()
    template_shapes = prepare_shapes(base, [template_id], tuple(args.structures), params, cache, args.n_jobs)
    shapes = {}
    for variant in VARIANTS:
        folder = work / f"variants_n{args.n_subjects}_seed{args.seed}_{args.degrees:g}deg" / variant
        ds = LabelMapFolder(root=str(folder), labels=LABELS, seed=args.seed)
        shapes[variant] = prepare_shapes(ds, subjects, tuple(args.structures), params, cache, args.n_jobs)
        print(f"  {variant}: shapes ready ({time.time() - t0:.0f} s)", flush=True)

    def describe(shape):
        kw = {"radius_rel": 0.10} if args.descriptor == "shot" else {}
        return compute_descriptor(args.descriptor, shape, None, **kw)

    rows = {}          # (variant, method) -> [error, drift] per subject and structure
    for structure in args.structures:
        tmpl = template_shapes[(template_id, structure)]
        for name in args.methods:
            matcher_name, mparams = METHODS[name]
            matcher = get_matcher(matcher_name, **mparams)
            needs = matcher_class(matcher_name).needs_descriptors
            F_T = describe(tmpl) if needs else None
            for sid in subjects:
                true = gt.map_points(tmpl.verts, template_id, sid)
                landed = {}
                for variant in VARIANTS:
                    S = shapes[variant][(sid, structure)]
                    F_S = describe(S) if needs else None
                    res = matcher.match(tmpl, S, F_T, F_S)
                    pts = res.registered_points(S)
                    M = motions[variant][sid]
                    err = np.linalg.norm(pts - (true @ M[:3, :3].T + M[:3, 3]), axis=1).mean()
                    Minv = np.linalg.inv(M)
                    landed[variant] = pts @ Minv[:3, :3].T + Minv[:3, 3]
                    drift = np.linalg.norm(landed[variant] - landed["original"], axis=1).mean()
                    rows.setdefault((variant, name, structure), []).append((err, drift))
            print(f"  {structure} {name} done ({time.time() - t0:.0f} s)", flush=True)

    lines = [f"## Scan pose: template {template_id} -> {len(subjects)} subjects re-gridded "
             f"(phantom n={args.n_subjects}, seed {args.seed}; rotated by {args.degrees:g}°; "
             f"descriptor {args.descriptor})", "",
             "Cells: mean error mm (mean drift mm against the original scan, rotation undone).", "",
             "| variant | method | " + " | ".join(args.structures) + " |",
             "|---|---|" + "---|" * len(args.structures)]
    for variant in VARIANTS:
        for name in args.methods:
            cells = []
            for structure in args.structures:
                a = np.asarray(rows[(variant, name, structure)])
                cells.append(f"{a[:, 0].mean():.2f} ({a[:, 1].mean():.3f})")
            lines.append(f"| {variant} | {name} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
