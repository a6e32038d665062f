"""Per-stage timings at the default size (a benchmark, not a test).

    python experiments/benchmark.py                 # every section but run
    python experiments/benchmark.py --only geometry correspondence
    python experiments/benchmark.py --only run --run-subjects 10 --n-jobs 2   # the stages of a run
    python experiments/benchmark.py --only ssm_stage --ssm-subjects 507        # the SSM stage at OAI scale

Each stage is timed as the best of ``--repeat`` runs (these machines are noisy; compare ratios
within one run). Targets are the issues' (2 CPU cores, 4K-vertex shapes, spectra and
descriptors cached); the paper's numbers are quoted where it gives them.

``run`` times the stages as a run executes them: ``train.py method=<--run-method> structure=all``
on a fresh phantom of ``--run-subjects`` subjects with ``--n-jobs`` workers and a cold cache, each
stage's wall time from the run's own log lines and its peak memory from the run's process tree
(:mod:`experiments.run_stages`, shared with ``experiments/scale.py``). Beside it, on the run's own
shapes and template -> subject pairs, per structure and in this process: kneefm's ``icp`` matcher
and a plain Open3D ICP (point-to-point, centroid start, maximum distance 10 mm then 3 mm, Open3D's
default criteria, nearest vertices), with each one's nearest-vertex error against the phantom's
ground truth.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ROWS: list[tuple[str, str, float, str]] = []


def timed(fn: Callable, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def record(section: str, name: str, seconds: float, target: str = "") -> None:
    ROWS.append((section, name, seconds, target))
    print(f"  {name:<52s} {seconds:9.4f} s   {target}", flush=True)


class Context:
    """Lazily built shared inputs: one phantom, its meshes, shapes and descriptors."""

    def __init__(self, workdir: Path):
        self.workdir = workdir
        self._phantom = None
        self._shapes = {}
        self._desc = {}

    @property
    def phantom(self):
        if self._phantom is None:
            from kneefm.data.phantom import PhantomConfig, generate_phantom
            from kneefm.data.folder import LabelMapFolder

            root = self.workdir / "phantom"
            generate_phantom(root, PhantomConfig(n_subjects=3, seed=0, n_jobs=1))
            self._phantom = LabelMapFolder(root)
        return self._phantom

    def shape(self, subject_index: int, structure: str):
        key = (subject_index, structure)
        if key not in self._shapes:
            from kneefm.geometry.pipeline import ShapeParams, compute_shape

            ds = self.phantom
            self._shapes[key] = compute_shape(ds, ds.ids[subject_index], structure, ShapeParams())
        return self._shapes[key]

    def descriptor(self, subject_index: int, structure: str, name: str = "shot"):
        key = (subject_index, structure, name)
        if key not in self._desc:
            from kneefm.descriptors import compute_descriptor

            self._desc[key] = compute_descriptor(name, self.shape(subject_index, structure))
        return self._desc[key]


def bench_geometry(ctx: Context, repeat: int) -> None:
    from kneefm.data.phantom import PhantomConfig, generate_subject
    from kneefm.geometry.build import make_shape
    from kneefm.geometry.geodesics import GeodesicSolver
    from kneefm.geometry.laplacian import cotangent_laplacian, eigenpairs, lumped_mass
    from kneefm.geometry.meshing import (MeshingParams, decimate, grid_steps, largest_component, mask_to_mesh,
                                         marching_cubes_world)

    print("geometry (issue 2)")
    record("geometry", "phantom subject (labels + autoseg + GT), 1 core",
           timed(lambda: generate_subject(1, PhantomConfig(n_jobs=1)), repeat), "target <= 2 s")
    ds = ctx.phantom
    lm = ds.read(ds.ids[0])
    mask = ds.structure_mask(lm, "FB")
    for grid_mm in (None, MeshingParams.bone_grid_mm):                   # every voxel, and as a run meshes FB
        steps = grid_steps(lm.affine, grid_mm)
        label = "every voxel" if grid_mm is None else f"every {'x'.join(map(str, steps))} voxels"
        record("geometry", f"marching cubes FB, {label} (crop, smooth, world mm)",
               timed(lambda: marching_cubes_world(mask, lm.affine, 0.5, steps), repeat))
        v, f = largest_component(*marching_cubes_world(mask, lm.affine, 0.5, steps))
        record("geometry", f"quadric decimation {len(f)} -> 8000 faces", timed(lambda: decimate(v, f, 8000), repeat))
    record("geometry", "mask -> mesh FB as a run meshes it (mask_to_mesh)",
           timed(lambda: mask_to_mesh(mask, lm.affine, MeshingParams(), structure="FB"), repeat), "target <= 0.3 s")
    v, f = decimate(v, f, 8000)
    W, m = cotangent_laplacian(v, f), lumped_mass(v, f)
    record("geometry", f"cotangent Laplacian + mass ({len(v)} verts)",
           timed(lambda: (cotangent_laplacian(v, f), lumped_mass(v, f)), repeat))
    record("geometry", f"k=35 eigenpairs shift-invert ({len(v)} verts)", timed(lambda: eigenpairs(W, m, 35), repeat),
           "target <= 0.3 s")
    record("geometry", "k=200 eigenpairs", timed(lambda: eigenpairs(W, m, 200), 1))
    solver = GeodesicSolver(v, f)
    record("geometry", "geodesics: heat method factorisation", timed(lambda: GeodesicSolver(v, f), repeat))
    record("geometry", "geodesics: 100 sources -> all vertices", timed(lambda: solver.distances(np.arange(100)), repeat))
    record("geometry", "make_shape total (normals, mass, k=35)", timed(lambda: make_shape(v, f, 35), repeat))


def bench_descriptors(ctx: Context, repeat: int) -> None:
    from kneefm.descriptors import compute_descriptor

    print("descriptors (issue 3)")
    shape = ctx.shape(0, "FC")
    for name, target in (("shot", "target <= 0.5 s"), ("fpfh", ""), ("hks", ""), ("wks", "")):
        record("descriptors", f"{name} ({shape.n_verts} verts, FC)", timed(lambda: compute_descriptor(name, shape), repeat),
               target)


def bench_correspondence(ctx: Context, repeat: int) -> None:
    from kneefm.correspondence import get_matcher

    print("correspondence per pair, spectra and descriptors cached (issue 3; paper Table 2: 0.36 / 1.75 / 13.11 s)")
    targets = {"icp": "target <= 0.1 s", "fm_procrustes": "target <= 0.1 s", "fm_optimization": "target <= 0.5 s"}
    for structure in ("FC", "FB"):
        t, s = ctx.shape(0, structure), ctx.shape(1, structure)
        dt, ds = ctx.descriptor(0, structure), ctx.descriptor(1, structure)
        for name in ("icp", "fm_procrustes", "fm_optimization"):
            matcher = get_matcher(name, **({"k": 35} if name != "icp" else {}))
            record("correspondence", f"{name} + refinement, {structure} ({t.n_verts}->{s.n_verts} verts)",
                   timed(lambda: matcher.match(t, s, dt, ds), repeat), targets[name])
        matcher = get_matcher("fm_procrustes", k=35, orientation_prior="none")
        record("correspondence", f"fm_procrustes, intrinsic only (no orientation prior), {structure}",
               timed(lambda: matcher.match(t, s, dt, ds), repeat))
        matcher = get_matcher("icp", deform_basis=20)
        record("correspondence", f"icp + smooth-deformation fit (non-rigid ICP, deform_basis=20), {structure}",
               timed(lambda: matcher.match(t, s), repeat))


def bench_fmnet(ctx: Context, repeat: int) -> None:
    import torch

    from kneefm.models.pairs import collate_pairs, shape_tensors
    from kneefm.models.fmnet import FMNet
    from kneefm.models.matcher import FMNetMatcher

    print("FMNet (issue 4; paper: 2.74 s inference)")
    t, s = ctx.shape(0, "FC"), ctx.shape(1, "FC")
    dt, ds = ctx.descriptor(0, "FC"), ctx.descriptor(1, "FC")
    net = FMNet("resmlp", {"in_dim": dt.shape[1], "width": 352, "n_blocks": 7})
    net.eval()
    item = {f"src_{k}": v for k, v in shape_tensors(t, dt, 35).items()}
    item.update({f"tgt_{k}": v for k, v in shape_tensors(s, ds, 35).items()})
    batch = collate_pairs([item])
    with torch.no_grad():
        record("fmnet", f"network forward + Procrustes C, one pair ({t.n_verts}/{s.n_verts} verts)",
               timed(lambda: net(batch, solver="procrustes"), repeat), "target <= 0.3 s")
    matcher = FMNetMatcher(net, k=35)
    record("fmnet", "FMNet matcher incl. refinement (template features cached)",
           timed(lambda: matcher.match(t, s, dt, ds), repeat))
    from kneefm.models.pairs import PairDataset, PreparedShape
    from kneefm.models.losses import soft_error_loss

    prepared = [PreparedShape.build(sh, d, n_anchors=1000) for sh, d in ((t, dt), (s, ds))]
    maps = {(0, 1): np.arange(t.n_verts) % s.n_verts, (1, 0): np.arange(s.n_verts) % t.n_verts}
    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    for subset, label in ((False, "all vertices (model.train_vertices=all)"),
                          (True, "1K samples + 1K anchors (train_vertices=sampled)")):
        pairs = PairDataset(prepared, maps, n_samples=1000, k=35, vertex_subset=subset)
        train_batch = collate_pairs([pairs[0]])

        def step():
            out = net(train_batch)
            loss = soft_error_loss(out["P"], train_batch["geodesics"], net.normalization)
            opt.zero_grad()
            loss.backward()
            opt.step()

        record("fmnet", f"training step, one pair, {label}", timed(step, repeat))


def bench_deep_fmap(ctx: Context, repeat: int) -> None:
    import torch

    from kneefm.models.deep_fmap import (DeepFMapMatcher, DeepFMapNet, DeepShape, TemplateFrame, input_width,
                                         shape_inputs, unsupervised_pair_loss)
    from kneefm.models.unsupervised_losses import UnsupervisedFMapLoss

    print("deep_fmap (DiffusionNet, unsupervised; targets: forward <= 50 ms at 4K vertices on one core, "
          "inference <= 0.3 s per pair without TTA, <= 2 s with it)")
    inputs = ("xyz", "normals", "wks")
    # seeded: the (barely trained) network decides how many refinement iterations the point maps
    # below take, so an unseeded one gave other timings on every run
    torch.manual_seed(0)
    t, s = ctx.shape(0, "FC"), ctx.shape(1, "FC")
    frame = TemplateFrame.of(t)
    record("deep_fmap", "inputs + DiffusionNet operators of one shape (own eigenpairs)",
           timed(lambda: DeepShape.build(s, shape_inputs(s, np.eye(4), frame, inputs), 35, 35), repeat))
    dt, ds = (DeepShape.build(x, shape_inputs(x, np.eye(4), frame, inputs), 35, 35) for x in (t, s))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    for width in (64, 128):
        net = DeepFMapNet(input_width(inputs), width=width, out_dim=width).eval()
        with torch.no_grad():
            record("deep_fmap", f"DiffusionNet forward, width {width}, {s.n_verts} verts, one thread",
                   timed(lambda: net.features(ds), repeat), "target <= 0.05 s")
    torch.set_num_threads(threads)
    net = DeepFMapNet(input_width(inputs)).train()
    loss, opt, rng = UnsupervisedFMapLoss(), torch.optim.Adam(net.parameters(), lr=1e-3), np.random.default_rng(0)

    def step():
        terms, _, _ = unsupervised_pair_loss(net, loss, dt, ds, None, 1000, rng)
        opt.zero_grad()
        terms["total"].backward()
        opt.step()

    record("deep_fmap", "training step, one pair (1K-vertex soft maps)", timed(step, repeat))
    for tta in (0, 5):
        matcher = DeepFMapMatcher(net.eval(), inputs, frame, k_eig=35, k=35, tta_steps=tta)
        matcher.match(t, s)                                  # template features cached
        record("deep_fmap", f"matcher per pair incl. pre-alignment and refinement, tta_steps={tta}",
               timed(lambda: matcher.match(t, s), repeat), "target <= 0.3 s" if tta == 0 else "target <= 2 s")
    # the refinements side by side on the same pair, on shapes with 50 eigenpairs (ZoomOut grows to them)
    from kneefm.geometry.pipeline import ShapeParams, compute_shape

    t50, s50 = (compute_shape(ctx.phantom, ctx.phantom.ids[i], "FC", ShapeParams(k=50)) for i in (0, 1))
    for label, params in (("refine=icp (k=35)", {"refine": "icp"}),
                          ("refine=zoomout 35 -> 50, step 5", {"refine": "zoomout", "zoomout_k_max": 50,
                                                              "zoomout_step": 5}),
                          ("refine=zoomout 35 -> 50, step 5, feature_weight=1",
                           {"refine": "zoomout", "zoomout_k_max": 50, "zoomout_step": 5, "feature_weight": 1.0}),
                          ("refine=zoomout 35 -> 50, step 5, feature_weight=1, feature_dims=16",
                           {"refine": "zoomout", "zoomout_k_max": 50, "zoomout_step": 5, "feature_weight": 1.0,
                            "feature_dims": 16}),
                          ("... + smooth-deformation fit (deform_basis=20; the default)",
                           {"refine": "zoomout", "zoomout_k_max": 50, "zoomout_step": 5, "feature_weight": 1.0,
                            "feature_dims": 16, "deform_basis": 20})):
        matcher = DeepFMapMatcher(net.eval(), inputs, TemplateFrame.of(t50), k_eig=35, k=35, **params)
        matcher.match(t50, s50)
        record("deep_fmap", f"matcher per pair, {label}", timed(lambda: matcher.match(t50, s50), repeat),
               "target <= 0.3 s")


def bench_ssm(ctx: Context, repeat: int) -> None:
    from kneefm.ssm import build_models, fit_shape, pca, robust_pca, specificity

    print("SSM on 250 subjects x 5 structures x 4K vertices (issue 5; paper: PCA 672 s, RPCA 15.8 s)")
    rng = np.random.default_rng(0)
    n, v = 250, 5 * 4000
    modes = np.linalg.qr(rng.standard_normal((3 * v, 12)))[0]
    coeff = rng.standard_normal((n, 12)) * np.linspace(30, 3, 12)
    data = (coeff @ modes.T + 0.05 * rng.standard_normal((n, 3 * v))).astype(np.float64)
    shapes = data.reshape(n, v, 3)
    slices = {s: slice(i * 4000, (i + 1) * 4000) for i, s in enumerate(("FB", "TB", "FC", "TCM", "TCL"))}
    record("ssm", "PCA (98% variance)", timed(lambda: pca(data), repeat), "target <= 5 s")
    record("ssm", "robust PCA (principal component pursuit)", timed(lambda: robust_pca(data), 1), "target <= 60 s")
    model = build_models(shapes, slices, scheme="pdm")["all"]
    target = shapes[0]
    record("ssm", "exact fit (Eq. 11)", timed(lambda: fit_shape(model, target), repeat), "target <= 0.1 s")
    record("ssm", "regularised fit (Eq. 13, LM, w=1)", timed(lambda: fit_shape(model, target, reg_weight=1.0), repeat),
           "target <= 2 s")
    record("ssm", "specificity, 500 samples, kept modes",
           timed(lambda: specificity(model, shapes, n_modes=[model.n_modes], n_samples=500), 1), "target <= 10 s")


def bench_ssm_stage(ctx: Context, repeat: int) -> None:
    """The SSM stage of a ``structure=all`` run (``kneefm.analysis.analyse``: GPA, CCA, PCA and
    SOMOS models, compactness, generalisation, specificity, the test set's exact fit; Dice off) on
    synthetic registered shapes of ``--ssm-subjects`` knees (80 % train), 5 structures x 4K vertices,
    with a slowly decaying spectrum (mode SDs 30 k^-0.8 mm, k <= 400, plus 0.05 mm noise) so that
    98 % of the variance keeps hundreds of modes, as a large cohort does."""
    from kneefm.analysis.report import analyse
    from kneefm.ssm import RegisteredSet

    n, v, names = ctx.args.ssm_subjects, 4000, ("FB", "TB", "FC", "TCM", "TCL")
    print(f"SSM stage (structure=all, Dice off) on {n} synthetic subjects x 5 structures x {v} vertices")
    rng = np.random.default_rng(0)
    k = min(400, n - 1)
    modes = np.linalg.qr(rng.standard_normal((3 * v * len(names), k)))[0]
    coeff = rng.standard_normal((n, k)) * (30.0 * np.arange(1, k + 1) ** -0.8)
    shapes = (coeff @ modes.T + 0.05 * rng.standard_normal((n, 3 * v * len(names)))).reshape(n, -1, 3)
    shapes += 100.0 * rng.standard_normal((1, shapes.shape[1], 3))
    points = {s: shapes[:, i * v:(i + 1) * v] for i, s in enumerate(names)}
    faces = {s: np.array([[0, 1, 2]], dtype=np.int64) for s in names}
    split = np.where(np.arange(n) < int(0.8 * n), "train", "test")
    registered = RegisteredSet.from_arrays([f"s{i:04d}" for i in range(n)], split, "s0000", points, faces)
    t = time.perf_counter()
    result = analyse(registered, {"dice": False})
    total = time.perf_counter() - t
    kept = {key: {p: m.n_modes for p, m in parts.items()} for key, parts in result.models.items()}
    print(f"  modes kept: {kept}")
    for stage, seconds in result.timings.items():
        record("ssm_stage", f"{stage} ({n} subjects)", seconds)
    record("ssm_stage", f"SSM stage, {n} subjects, Dice off", total, "target <= 20 s at 30 subjects")


def plain_open3d_icp(template, subject) -> np.ndarray:
    """The reference ICP: Open3D point-to-point from aligned centroids, max correspondence
    distance 10 mm then 3 mm (Open3D's default criteria), then each template vertex's nearest
    subject vertex: ``t2s`` (n_T,) int64."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    reg = o3d.pipelines.registration
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(template.verts))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(subject.verts))
    T = np.eye(4)
    T[:3, 3] = subject.verts.mean(axis=0) - template.verts.mean(axis=0)
    for distance in (10.0, 3.0):
        T = reg.registration_icp(src, dst, distance, T, reg.TransformationEstimationPointToPoint()).transformation
    moved = template.verts @ np.asarray(T)[:3, :3].T + np.asarray(T)[:3, 3]
    return cKDTree(subject.verts).query(moved)[1].astype(np.int64)


def timed_maps(match: Callable, subjects: list, repeat: int) -> tuple[float, list]:
    """Best of ``repeat`` of ``match(subject)`` over all ``subjects``, per subject, and the maps."""
    maps: list = []

    def once():
        maps[:] = [match(sub) for sub in subjects]

    return timed(once, repeat) / len(subjects), maps


def bench_run(ctx: Context, repeat: int) -> None:
    import json

    from omegaconf import OmegaConf

    from experiments.run_stages import newest_run_dir, run_train
    from kneefm.correspondence import get_matcher
    from kneefm.geometry.pipeline import prepare_shapes
    from kneefm.runs.datasets import build_dataset, ground_truth_for
    from kneefm.runs.train import shape_params_from

    args = ctx.args
    n, method = args.run_subjects, args.run_method
    print(f"run: train.py method={method} structure=all, {n} subjects, n_jobs={args.n_jobs}, cold cache "
          "(stages as the run logs them; issue 13)")
    work = ctx.workdir / "run"
    overrides = [f"method={method}", "structure=all", f"data.n_subjects={n}", f"n_jobs={args.n_jobs}",
                 f"paths.data_dir={work / 'data'}", f"paths.log_dir={work / 'logs'}", *args.run_overrides]
    rec = run_train(overrides, work / "train.log")
    if rec.returncode != 0:
        print(Path(rec.log_path).read_text()[-3000:])
        raise SystemExit(f"the run failed (exit {rec.returncode}); its log: {rec.log_path}")
    memory = f"peak RSS {rec.peak_rss_mb:.0f} MB" + (f", PSS {rec.peak_pss_mb:.0f} MB" if rec.peak_pss_mb else "")
    record("run", f"whole run ({memory})", rec.wall_s)
    for st in rec.stages:
        what = f"{st.items} items, " if st.items else ""
        peak = f"peak RSS {st.peak_rss_mb:.0f} MB" if st.peak_rss_mb is not None else ""
        record("run", ("  " if st.parent else "") + st.name[:50], st.wall_s if st.wall_s is not None else float("nan"),
               what + peak)
    run_dir = newest_run_dir(work / "logs", f"{method}_all")
    cfg = OmegaConf.load(run_dir / ".hydra" / "config.yaml")         # shape settings and cache of the run
    metrics = json.loads((run_dir / "metrics.json").read_text())
    template_id = str(np.load(run_dir / "registered.npz")["template_id"])
    dataset = build_dataset(OmegaConf.load(run_dir / "run.yaml").data)
    structures = tuple(cfg.structure.structures)
    # the run's own shapes: every one a hit in the cache the run filled
    shapes = prepare_shapes(dataset, list(dataset.ids), structures, shape_params_from(cfg), cfg.paths.cache_dir)
    truth = ground_truth_for(dataset)
    subjects = [i for i in dataset.ids if i != template_id]
    icp = get_matcher("icp", **OmegaConf.to_container(OmegaConf.load(ROOT / "conf" / "method" / "icp.yaml").params))
    print(f"ICP per pair on the run's {len(subjects)} template -> subject pairs, this process "
          "(kneefm icp vs plain Open3D ICP; error: nearest vertex vs ground truth)")
    for s in structures:
        t = shapes[(template_id, s)]
        pairs = [shapes[(sid, s)] for sid in subjects]

        def err(maps):
            return np.mean([np.linalg.norm(sub.verts[m] - truth.map_points(t.verts, template_id, sid), axis=1).mean()
                            for sid, sub, m in zip(subjects, pairs, maps)])

        t_kneefm, kneefm_maps = timed_maps(lambda sub: icp.match(t, sub).t2s, pairs, repeat)
        t_o3d, o3d_maps = timed_maps(lambda sub: plain_open3d_icp(t, sub), pairs, repeat)
        in_run = metrics.get("test", {}).get(s, {}).get("time_per_pair_s") if method == "icp" else None
        record("run", f"kneefm icp per pair, {s} ({t.n_verts} verts)", t_kneefm,
               f"error {err(kneefm_maps):.2f} mm" + (f"; in the run's workers {in_run:.3f} s" if in_run else ""))
        record("run", f"plain Open3D ICP per pair, {s}", t_o3d, f"error {err(o3d_maps):.2f} mm")


SECTIONS = {"geometry": bench_geometry, "descriptors": bench_descriptors, "correspondence": bench_correspondence,
            "fmnet": bench_fmnet, "deep_fmap": bench_deep_fmap, "ssm": bench_ssm, "ssm_stage": bench_ssm_stage,
            "run": bench_run}
#: sections that run only when named (a whole train.py run)
ON_REQUEST = ("run", "ssm_stage")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", nargs="*", choices=list(SECTIONS), default=None)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--threads", type=int, default=min(2, os.cpu_count() or 1),
                        help="torch threads (use 1 when other jobs share the cores)")
    parser.add_argument("--ssm-subjects", type=int, default=507, help="ssm_stage: synthetic subjects")
    parser.add_argument("--run-subjects", type=int, default=10, help="run: phantom subjects")
    parser.add_argument("--run-method", default="icp", help="run: train.py method")
    parser.add_argument("--n-jobs", type=int, default=2, help="run: train.py n_jobs (workers)")
    parser.add_argument("--run-overrides", nargs="*", default=[], help="run: more train.py overrides")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        ctx = Context(Path(tmp))
        ctx.args = args
        for name in args.only or [s for s in SECTIONS if s not in ON_REQUEST]:
            SECTIONS[name](ctx, args.repeat)
    print("\n| section | stage | seconds | target |\n|---|---|---|---|")
    for section, name, seconds, target in ROWS:
        print(f"| {section} | {name} | {seconds:.4f} | {target} |")


if __name__ == "__main__":
    main()
