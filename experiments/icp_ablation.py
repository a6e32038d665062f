"""ICP ablation: kneefm's rigid ICP against a plain Open3D point-to-point ICP, one difference at a time.

Issue item "ICP at least as good as a plain one". On real knees kneefm's ``icp`` matcher lost to a
plain Open3D point-to-point ICP started from aligned centroids (identity rotation, max
correspondence distance 10 mm then 3 mm) on FB, FC and TCM. This script maps the template (the
training subject closest to the median, :func:`kneefm.runs.template.choose_template`) to every
other subject of a small phantom, for every structure, with

* ``plain``: that plain ICP (Open3D defaults otherwise: <= 30 steps, relative 1e-6 stops, all points),
* ``v0``: kneefm's ``rigid_icp`` as it was before this change (frozen copy below: 5 starts, 60° cap,
  point-to-plane, levels 0.5/0.15/0.05/0.02 × RMS radius, coarse levels on a random 800-point
  subsample, selection by the symmetric closest-point score),
* ``v0-<x>``: ``v0`` with one difference ``x`` to ``plain`` removed (``v0-all``: all of them),
* ``kneefm``: :func:`kneefm.correspondence.icp.rigid_icp` as it is now (``icp_pointmap`` defaults),
  and ``kneefm<±x>``: it with one parameter changed (``kneefm-rowfps``: the same, with the former
  row-wise farthest-point sampling, the same samples: the before of its speed-up),

on the phantom subjects as generated, on vertex-permuted copies (for the order dependence) and on
*moved* copies: each subject (all its structures) rotated by 10-20° about a random axis through
the image centre, shifted by up to 10 mm and vertex-permuted; the true map moves with it.
Reported per structure and method: mean euclidean correspondence error (mm) over every template
vertex of every pair, the number of *flipped* pairs (> 25 % of the template vertices > 10 mm from
their true position), seconds per pair (ICP + nearest-vertex query, single-threaded, all methods
timed in turn in one process; before each call the farthest-point memo holds the template's
samples and not the subject's, as in a ``method=icp`` run), how far the registered template moves on the permuted / moved copy
(motion undone) against the original (mean mm; an invariant method gives 0), and in how many pairs
the symmetric RMS closest-point distance exceeds the plain ICP's.

    nice -n 10 .venv/bin/python experiments/icp_ablation.py       # 16-subject phantom, ~16 min on 2 shared cores
    nice -n 10 .venv/bin/python experiments/icp_ablation.py --n-subjects 12 --methods plain v0 kneefm
    nice -n 10 .venv/bin/python experiments/icp_ablation.py --pseudo-gt 8    # the pseudo-GT stage's ICPs

``--pseudo-gt N``: instead of the ablation, the ICPs of FMNet's pseudo-ground-truth stage
(:func:`kneefm.correspondence.pseudo_gt.icp_both_directions`, one per unordered pair of the first
``N`` subjects, both nearest-vertex maps, the farthest-point memo kept across pairs as in a worker of
that stage) per structure, against the plain ICP plus the same two nearest-vertex maps, and against
kneefm as it was before (row-wise farthest-point sampling, ``n_start=None``); the three interleaved
pair by pair, the maps checked identical between the two kneefm variants.

The phantom is generated on first use under ``--data-root`` (default
``data/icp_ablation/phantom_n<N>_seed<S>``, no autoseg, ~30 s), shapes are cached in ``--cache``
(~2 min the first time). Outputs: ``results.md`` (printed too) and ``pairs.csv`` (one row per pair,
variant and method) in ``--out`` (default ``experiments/outputs/icp_ablation/``).
"""

from __future__ import annotations

import argparse
import collections
import csv
import dataclasses
import os
import sys
import time
import zlib
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")   # before open3d: single-threaded, comparable timings

import numpy as np  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from kneefm.correspondence import icp as kicp  # noqa: E402
from kneefm.geometry import sampling  # noqa: E402
from kneefm.linalg import axis_angle_rotation  # noqa: E402

STRUCTURES = ("FB", "TB", "FC", "TCM", "TCL")
LABELS = {"FB": 1, "FC": 2, "TB": 3, "TCM": 4, "TCL": 5}
FLIP_FRACTION, FLIP_MM = 0.25, 10.0


# ------------------------------------------------------------------------------------ the baselines
def plain_icp(src: np.ndarray, dst: np.ndarray, levels_mm=(10.0, 3.0)) -> np.ndarray:
    """Plain Open3D point-to-point ICP from aligned centroids (identity rotation): 4×4 src -> dst."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    a, b = kicp._cloud(src), kicp._cloud(dst)
    T = np.eye(4)
    T[:3, 3] = dst.mean(0) - src.mean(0)
    for d in levels_mm:
        T = np.asarray(reg.registration_icp(a, b, d, T, reg.TransformationEstimationPointToPoint()).transformation)
    return T


def v0_rigid_icp(source, target, target_normals=None, *, source_weights=None, target_weights=None,
                 method="point_to_plane", candidates="all", distance_fractions=(0.5, 0.15, 0.05, 0.02),
                 max_iter=30, n_coarse=800, seed=0, max_rotation_deg=60.0, levels_mm=None) -> np.ndarray:
    """kneefm's ``rigid_icp`` before this change (commit c3c64f3), frozen for the ablation; returns 4×4.

    ``levels_mm`` (ablation only) replaces the radius-relative levels by absolute distances."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    src, dst = np.asarray(source, float), np.asarray(target, float)
    estimation = (reg.TransformationEstimationPointToPlane() if method == "point_to_plane"
                  else reg.TransformationEstimationPointToPoint(False))
    radius = float(np.sqrt(np.mean(np.sum((dst - dst.mean(0)) ** 2, axis=1))))
    distances = list(levels_mm) if levels_mm is not None else [f * radius for f in distance_fractions]
    rng = np.random.default_rng(seed)
    s_idx = rng.choice(len(src), min(n_coarse, len(src)), replace=False)
    d_idx = rng.choice(len(dst), min(n_coarse, len(dst)), replace=False)
    normals = target_normals
    src_full, dst_full = kicp._cloud(src), kicp._cloud(dst, normals)
    src_sub = kicp._cloud(src[s_idx])
    dst_sub = kicp._cloud(dst[d_idx], None if normals is None else normals[d_idx])
    dst_tree, src_tree = cKDTree(dst), cKDTree(src)
    criteria = reg.ICPConvergenceCriteria(relative_fitness=1e-9, relative_rmse=1e-9, max_iteration=max_iter)

    def score(T):
        fwd = dst_tree.query(kicp._apply(T, src[s_idx]))[0]
        bwd = src_tree.query(kicp._apply(np.linalg.inv(T), dst[d_idx]))[0]
        return float(0.5 * (np.mean(fwd ** 2) + np.mean(bwd ** 2)))

    results = []
    for T in kicp.start_candidates(src, dst, source_weights, target_weights, candidates):
        for dist in distances[:-1]:
            T = np.asarray(reg.registration_icp(src_sub, dst_sub, dist, T, estimation, criteria).transformation)
        results.append((score(T), T))
    scores = np.array([s for s, _ in results])
    allowed = np.ones(len(results), dtype=bool)
    if max_rotation_deg is not None:
        allowed = np.array([kicp.rotation_angle_deg(T) <= max_rotation_deg for _, T in results])
        if not allowed.any():
            allowed[:] = True
    best = int(np.argmin(np.where(allowed, scores, np.inf)))
    T = results[best][1]
    T_fine = np.asarray(reg.registration_icp(src_full, dst_full, distances[-1], T, estimation, criteria).transformation)
    return T_fine if score(T_fine) <= scores[best] else T


class fps_implementation:
    """Context: :mod:`kneefm.geometry.sampling` with another sampler and its own memo (both restored)."""

    def __init__(self, fn, cache):
        self.fn, self.cache = fn, cache

    def __enter__(self):
        self.saved = sampling._farthest_point_sample, sampling._FPS_CACHE
        sampling._farthest_point_sample, sampling._FPS_CACHE = self.fn, self.cache

    def __exit__(self, *exc):
        sampling._farthest_point_sample, sampling._FPS_CACHE = self.saved


def _row_wise_fps():
    """The former row-wise farthest-point loop (kept as the oracle of tests/correspondence/test_icp.py)."""
    from tests.correspondence.test_icp import _row_wise_farthest_point_sample

    return _row_wise_farthest_point_sample


_ROW_CACHE = collections.OrderedDict()      # the row-wise sampler's own memo (same indices, no shared hits)


def _kneefm_rowfps(**kw):
    def fn(t, s):
        with fps_implementation(_row_wise_fps(), _ROW_CACHE):
            return _kneefm(**kw)(t, s)
    return fn


def prime_samples(template) -> None:
    """The farthest-point memo of a ``method=icp`` run: the template's samples drawn, no subject's."""
    for fn, cache in ((sampling._farthest_point_sample, sampling._FPS_CACHE), (_row_wise_fps(), _ROW_CACHE)):
        cache.clear()
        with fps_implementation(fn, cache):
            for n in (250, 500, 800):
                sampling.farthest_point_indices(template.verts, n)


def _v0(**kw):
    return lambda t, s: v0_rigid_icp(t.verts, s.verts, s.normals, source_weights=t.vertex_areas,
                                     target_weights=s.vertex_areas, **kw)


def _kneefm(**kw):
    return lambda t, s: kicp.shape_icp(t, s, **kw).transform


#: name -> (description, f(template Shape, subject Shape) -> 4×4 template -> subject)
METHODS = {
    "plain": ("Open3D point-to-point, centroids, 10 then 3 mm", lambda t, s: plain_icp(t.verts, s.verts)),
    "v0": ("kneefm rigid_icp before this change", _v0()),
    "v0-pca": ("v0, candidates='identity' (no principal-axes starts)", _v0(candidates="identity")),
    "v0-cap": ("v0, max_rotation_deg=None (no 60° cap)", _v0(max_rotation_deg=None)),
    "v0-plane": ("v0, method='point_to_point'", _v0(method="point_to_point")),
    "v0-last": ("v0, last level (0.02 R) removed: 0.5/0.15/0.05 R", _v0(distance_fractions=(0.5, 0.15, 0.05))),
    "v0-rel": ("v0, absolute levels 10 then 3 mm instead of fractions of R", _v0(levels_mm=(10.0, 3.0))),
    "v0-sub": ("v0, coarse levels on all points (no subsample)", _v0(n_coarse=10 ** 9)),
    "v0-all": ("v0 with all five removed (= plain, but 30 fixed iterations, coarse on a subsample)",
               _v0(candidates="identity", max_rotation_deg=None, method="point_to_point", levels_mm=(10.0, 3.0))),
    "kneefm": ("kneefm rigid_icp now (icp_pointmap defaults: started from the two knees' alignment)", _kneefm()),
    "kneefm-scanner": ("kneefm, align_frame='scanner' (started from the identity: the scanner frame)",
                       _kneefm(align_frame="scanner")),
    "kneefm-rowfps": ("kneefm, the former row-wise farthest-point sampling (same samples; timing before)",
                      _kneefm_rowfps()),
    "kneefm-start500": ("kneefm, n_start=None (principal-axes starts on all 500 sample points, as before)",
                        _kneefm(n_start=None)),
    "kneefm+rot": ("kneefm, rotation_search_deg=(30, 60, 90) (rotation-equivariant start 0)",
                   _kneefm(rotation_search_deg=(30.0, 60.0, 90.0), n_coarse=250)),
    "kneefm-pca": ("kneefm, candidates='identity' (the plain ICP + lowest-scoring level)", _kneefm(candidates="identity")),
    "kneefm+plane": ("kneefm, method='point_to_plane' (point-to-plane refinement as a further candidate)",
                     _kneefm(method="point_to_plane")),
    "kneefm-rel": ("kneefm, levels 0.3 / 0.09 × target RMS radius (≈ 10 / 3 mm on a femur)",
                   _kneefm(distance_fractions=(0.3, 0.09))),
    "kneefm-cap": ("kneefm, max_rotation_deg=None", _kneefm(max_rotation_deg=None)),
    "kneefm-n800": ("kneefm, n_coarse=800 (a larger farthest-point sample)", _kneefm(n_coarse=800)),
    "kneefm-m10": ("kneefm, margin=0.1 (an alternative wins on a 10 % lower symmetric RMS)", _kneefm(margin=0.1)),
}


# ------------------------------------------------------------------------------------ data
def load_phantom(root: Path, n_subjects: int, seed: int, cache: Path):
    from kneefm.data.folder import LabelMapFolder
    from kneefm.data.phantom import PhantomConfig, PhantomGroundTruth, generate_phantom
    from kneefm.geometry.pipeline import ShapeParams, prepare_shapes
    from kneefm.runs.template import choose_template

    generate_phantom(root, PhantomConfig(n_subjects=n_subjects, seed=seed, autoseg=False))
    ds = LabelMapFolder(root=str(root), labels=LABELS, seed=seed)
    template_id = choose_template(ds, "auto", cache)
    shapes = prepare_shapes(ds, ds.ids, STRUCTURES, ShapeParams(), cache)
    return ds.ids, template_id, shapes, PhantomGroundTruth(root)


def random_motion(rng, max_deg: float, max_mm: float, center) -> np.ndarray:
    """4×4 rotation of U(max_deg/2, max_deg) degrees about a random axis through ``center``, then a
    translation of up to ``max_mm``."""
    axis = rng.normal(size=3)
    R = axis_angle_rotation(axis, np.deg2rad(rng.uniform(max_deg / 2, max_deg)))
    t = rng.normal(size=3)
    t *= rng.uniform(0, max_mm) / np.linalg.norm(t)
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R, center - R @ center + t
    return M


def moved_copy(shape, M: np.ndarray, perm: np.ndarray):
    """``shape`` rigidly moved by ``M`` with vertex ``i`` relabelled ``perm[i]`` (its knee anchor moved too)."""
    def relabel(a):
        out = np.empty_like(a)
        out[perm] = a
        return out

    return dataclasses.replace(shape, verts=relabel(kicp._apply(M, shape.verts)),
                               anchor=None if shape.anchor is None else kicp._apply(M, shape.anchor),
                               normals=relabel(shape.normals @ M[:3, :3].T), faces=perm[shape.faces],
                               vertex_areas=relabel(shape.vertex_areas), evecs=relabel(shape.evecs))


def symmetric_rms(T: np.ndarray, src: np.ndarray, dst: np.ndarray) -> float:
    """sqrt of the mean of the two mean squared closest-point distances, on all points (mm)."""
    fwd = cKDTree(dst).query(kicp._apply(T, src))[0]
    bwd = cKDTree(src).query(kicp._apply(np.linalg.inv(T), dst))[0]
    return float(np.sqrt(0.5 * (np.mean(fwd ** 2) + np.mean(bwd ** 2))))


# ------------------------------------------------------------------------------------ run
def run(args) -> list[dict]:
    import open3d  # noqa: F401  (not inside the first timed call)

    ids, template_id, shapes, gt = load_phantom(Path(args.data_root), args.n_subjects, args.seed, Path(args.cache))
    subjects = [s for s in ids if s != template_id]
    center = np.asarray(gt.meta["config"]["image_center"], float)
    rng = np.random.default_rng(args.seed + 12345)
    motions = {sid: random_motion(rng, args.rotation_deg, args.translation_mm, center) for sid in subjects}
    print(f"template {template_id}, {len(subjects)} subjects, structures {', '.join(args.structures)}, "
          f"methods {', '.join(args.methods)}", flush=True)
    rows = []
    t_start = time.time()
    for structure in args.structures:
        tmpl = shapes[(template_id, structure)]
        for sid in subjects:
            subj = shapes[(sid, structure)]
            true = gt.map_points(tmpl.verts, template_id, sid)
            M = motions[sid]
            perm = np.random.default_rng(zlib.crc32(f"{sid}/{structure}".encode())).permutation(subj.n_verts)
            variants = {"phantom": (subj, true, np.eye(4)), "permuted": (moved_copy(subj, np.eye(4), perm), true, np.eye(4)),
                        "moved": (moved_copy(subj, M, perm), kicp._apply(M, true), M)}
            unmoved = {}
            for variant, (S, true_pts, M) in variants.items():
                tree = cKDTree(S.verts)
                for name in args.methods:
                    fn = METHODS[name][1]
                    prime_samples(tmpl)
                    t0 = time.perf_counter()
                    T = fn(tmpl, S)
                    t2s = tree.query(kicp._apply(T, tmpl.verts))[1]
                    seconds = time.perf_counter() - t0
                    err = np.linalg.norm(S.verts[t2s] - true_pts, axis=1)
                    landed = kicp._apply(T, tmpl.verts)
                    if variant == "phantom":
                        unmoved[name] = landed
                        drift = float("nan")
                    else:
                        drift = float(np.mean(np.linalg.norm(kicp._apply(np.linalg.inv(M), landed) - unmoved[name],
                                                             axis=1)))
                    rows.append(dict(structure=structure, subject=sid, variant=variant, method=name,
                                     error_mm=float(err.mean()), flipped=bool(np.mean(err > FLIP_MM) > FLIP_FRACTION),
                                     seconds=seconds, sym_rms_mm=symmetric_rms(T, tmpl.verts, S.verts),
                                     rotation_deg=kicp.rotation_angle_deg(T), drift_mm=drift))
        print(f"  {structure} done ({time.time() - t_start:.0f} s)", flush=True)
    return rows


def pseudo_gt_timing(args) -> str:
    """Seconds per pair of the pseudo-ground-truth ICPs (module docstring, ``--pseudo-gt``): markdown."""
    from kneefm.correspondence.pseudo_gt import icp_both_directions

    ids, _, shapes, _ = load_phantom(Path(args.data_root), args.n_subjects, args.seed, Path(args.cache))
    subjects = ids[: args.pseudo_gt]
    pairs = [(a, b) for i, a in enumerate(subjects) for b in subjects[i + 1:]]
    sampling._FPS_CACHE.clear()
    _ROW_CACHE.clear()

    def plain(A, B):
        T = plain_icp(A.verts, B.verts)
        a2b = cKDTree(B.verts).query(kicp._apply(T, A.verts), workers=-1)[1]
        b2a = cKDTree(A.verts).query(kicp._apply(np.linalg.inv(T), B.verts), workers=-1)[1]
        return a2b, b2a

    def before(A, B):
        with fps_implementation(_row_wise_fps(), _ROW_CACHE):
            return icp_both_directions(A, B, n_start=None)

    fns = {"plain": plain, "kneefm": icp_both_directions, "before": before}
    out = [f"## Pseudo-ground-truth ICPs: {len(pairs)} unordered pairs of {len(subjects)} phantom subjects per "
           "structure (one ICP and both nearest-vertex maps each; interleaved; single-threaded)\n",
           "| structure | plain s/pair | kneefm s/pair | kneefm / plain | kneefm before s/pair | before / plain | "
           "maps identical |", "|---|---|---|---|---|---|---|"]
    for structure in args.structures:
        seconds = {name: [] for name in fns}
        identical = True
        for n, (a, b) in enumerate(pairs):
            A, B = shapes[(a, structure)], shapes[(b, structure)]
            names = list(fns)[n % 3:] + list(fns)[:n % 3]        # rotate the order: no method always first
            maps = {}
            for name in names:
                t0 = time.perf_counter()
                maps[name] = fns[name](A, B)
                seconds[name].append(time.perf_counter() - t0)
            identical &= all(np.array_equal(x, y) for x, y in zip(maps["kneefm"], maps["before"]))
        med = {name: float(np.median(v)) for name, v in seconds.items()}
        out.append(f"| {structure} | {med['plain']:.3f} | {med['kneefm']:.3f} | {med['kneefm'] / med['plain']:.2f}× | "
                   f"{med['before']:.3f} | {med['before'] / med['plain']:.2f}× | {identical} |")
        print(out[-1], flush=True)
    out.append("\nMedian seconds per pair; the farthest-point memo kept across the pairs (as in one worker of the "
               "stage), each sampler with its own memo. before: kneefm before issue 13 (row-wise farthest-point "
               "sampling, principal-axes starts on all 500 sample points: n_start=None).")
    return "\n".join(out) + "\n"


def _losses(rows: list[dict], method: str, variant: str) -> str:
    """Pairs where ``method``'s symmetric RMS (all points) exceeds the plain ICP's by > 0.1 %: count / pairs."""
    plain = {(r["structure"], r["subject"]): r["sym_rms_mm"] for r in rows if r["method"] == "plain"
             and r["variant"] == variant}
    mine = [(r["sym_rms_mm"], plain.get((r["structure"], r["subject"]))) for r in rows
            if r["method"] == method and r["variant"] == variant]
    if not plain or not mine:
        return "-"
    return f"{sum(a > 1.001 * b for a, b in mine)}/{len(mine)}"


def tables(rows: list[dict], methods, structures) -> str:
    out = []
    for variant in ("phantom", "moved"):
        head = ["method"] + [f"{s} mm (flips)" for s in structures] + ["mean mm", "flips", "s/pair", "s/pair vs plain"]
        head += ["order drift mm", "sym RMS > plain"] if variant == "phantom" else ["drift mm", "sym RMS > plain"]
        n_pairs = len({(r["subject"]) for r in rows if r["variant"] == variant})
        out.append(f"\n### {variant}: template -> {n_pairs} subjects"
                   + (" (rigidly moved 10-20° + <= 10 mm and vertex-permuted)" if variant == "moved" else "") + "\n")
        out.append("| " + " | ".join(head) + " |")
        out.append("|" + "---|" * len(head))
        sel = [r for r in rows if r["variant"] == variant]
        t_plain = np.mean([r["seconds"] for r in sel if r["method"] == "plain"]) if "plain" in methods else np.nan
        for m in methods:
            rs = [r for r in sel if r["method"] == m]
            cells = [m]
            for s in structures:
                e = [r["error_mm"] for r in rs if r["structure"] == s]
                f = sum(r["flipped"] for r in rs if r["structure"] == s)
                cells.append(f"{np.mean(e):.2f} ({f})")
            t = np.mean([r["seconds"] for r in rs])
            cells += [f"{np.mean([r['error_mm'] for r in rs]):.2f}", str(sum(r["flipped"] for r in rs)),
                      f"{t:.3f}", f"{t / t_plain:.2f}×"]
            drift_rows = [r for r in rows if r["method"] == m and r["variant"] == ("permuted" if variant == "phantom"
                                                                                  else "moved")]
            cells.append(f"{np.mean([r['drift_mm'] for r in drift_rows]):.3f}" if drift_rows else "-")
            cells.append(_losses(rows, m, variant))
            out.append("| " + " | ".join(cells) + " |")
    out.append("\n### seconds per pair by structure (phantom and moved copies)\n")
    out.append("| method | " + " | ".join(structures) + " |")
    out.append("|" + "---|" * (len(structures) + 1))
    for m in methods:
        out.append(f"| {m} | " + " | ".join(
            f"{np.mean([r['seconds'] for r in rows if r['method'] == m and r['structure'] == s and r['variant'] != 'permuted']):.3f}"
            for s in structures) + " |")
    legend = ["", "Methods (`-x`: v0 with difference x removed):", ""] + [f"- `{m}`: {METHODS[m][0]}" for m in methods]
    return "\n".join(out + legend) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(prog="experiments/icp_ablation.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n-subjects", type=int, default=16)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--data-root", default=None, help="phantom folder (default data/icp_ablation/phantom_n<N>_seed<S>)")
    p.add_argument("--cache", default=str(ROOT / "data" / "icp_ablation" / "cache"))
    p.add_argument("--structures", nargs="*", default=list(STRUCTURES))
    p.add_argument("--methods", nargs="*", default=list(METHODS), choices=list(METHODS))
    p.add_argument("--rotation-deg", type=float, default=20.0)
    p.add_argument("--translation-mm", type=float, default=10.0)
    p.add_argument("--out", default=str(ROOT / "experiments" / "outputs" / "icp_ablation"))
    p.add_argument("--pseudo-gt", type=int, default=0, metavar="N",
                   help="time the pseudo-ground-truth ICPs of the first N subjects instead (module docstring)")
    args = p.parse_args(argv)
    args.data_root = args.data_root or str(ROOT / "data" / "icp_ablation" / f"phantom_n{args.n_subjects}_seed{args.seed}")
    if args.pseudo_gt:
        md = pseudo_gt_timing(args)
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "pseudo_gt_timing.md").write_text(md)
        print(md)
        return
    rows = run(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "pairs.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    md = (f"## ICP ablation on the phantom (n_subjects={args.n_subjects}, seed={args.seed})\n\n"
          "Cells: mean euclidean correspondence error (mm) over every template vertex of every pair (flipped pairs: "
          "> 25 % of the template vertices > 10 mm off). s/pair: seconds per pair, single-threaded (ICP + nearest "
          "vertices). order drift / drift: mean distance (mm) between the registered template on the vertex-permuted "
          "/ moved and permuted copy (motion undone) and on the original. sym RMS > plain: pairs whose symmetric RMS "
          "closest-point distance (all points) exceeds the plain ICP's by > 0.1 %.\n"
          + tables(rows, args.methods, args.structures))
    (out / "results.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
