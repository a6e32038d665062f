"""The smooth-deformation fit of ``deep_fmap``'s registration, ablated on a run's trained networks.

    python train.py method=deep_fmap structure=all callbacks.ssm=null            # any deep_fmap run
    python experiments/deformation_fit_ablation.py logs/runs/<run> --n-subjects 8
    python experiments/deformation_fit_ablation.py <run> --variants none plane:20:1:0.03 20:1:0.3 20:3:0

Each subject is matched once with the run's checkpoints and the fit switched off (the map and its
precise projection, ``none``); every variant ``[plane:|point:]m:w:mu`` then fits the template to
the subject from that map (:func:`~kneefm.correspondence.deformation_fit.fit_smooth_deformation`:
point-to-plane or point-to-point data term (no prefix: point-to-point), ``m`` eigenfunctions,
normal weight ``w`` mm, map weight ``mu``; the iterations on a 1000-vertex farthest-point sample,
to a ``--tol`` (0.02 mm, the matchers' default) change of the deformation or ``--max-iter``). ``oracle m`` is the true
displacement projected on the first ``m`` eigenfunctions (how well such a basis can represent the
ground truth; it does not land on the surface). Prints mean / p90 mm against the phantom's ground
truth, the mean iteration count and seconds of the fit, per structure; writes
``experiments/outputs/deformation_fit_ablation.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

DEFAULT_VARIANTS = ("none", "plane:20:1:0.03", "plane:20:1:0.1", "plane:20:1:0.01", "plane:20:3:0.03",
                    "plane:10:1:0.03", "plane:30:1:0.03", "20:1:0.3", "20:3:0", "oracle20")


def parse_variant(text: str) -> tuple[str, tuple]:
    """``"none"``, ``"oracle<m>"`` or ``"[plane:|point:]m:w:mu"`` -> (kind, parameters); parameters of
    a fit: (m, w, mu, data term), no prefix meaning point-to-point."""
    if text == "none":
        return "none", ()
    if text.startswith("oracle"):
        return "oracle", (int(text[len("oracle"):]),)
    parts = text.split(":")
    term = parts.pop(0) if parts and parts[0] in ("plane", "point") else "point"
    try:
        m, w, mu = parts
        return "fit", (int(m), float(w), float(mu), term)
    except ValueError:
        raise SystemExit(f"variant {text!r}: expected none, oracle<m> or [plane:|point:]m:w:mu "
                         "(e.g. plane:20:1:0.03)") from None


def load_run(run: Path, structures):
    """The run's shapes (template first), its ground truth and its config."""
    from omegaconf import OmegaConf

    from kneefm.runs.datasets import build_dataset, ground_truth_for
    from kneefm.runs.preflight import register_resolvers
    from kneefm.runs.shape_data import ShapeDataModule
    from kneefm.runs.train import shape_params_from

    register_resolvers()
    cfg = OmegaConf.load(run / ".hydra" / "config.yaml")
    dataset = build_dataset(cfg.data, n_jobs=1)
    dm = ShapeDataModule(dataset, tuple(structures), shape_params_from(cfg), None, cache_dir=cfg.paths.cache_dir,
                         n_jobs=1, template=str(cfg.template),
                         common_fov_margin_mm=cfg.shape.get("common_fov_margin_mm"))
    dm.setup()
    truth = ground_truth_for(dataset)
    if truth is None:
        raise SystemExit(f"{run}: its dataset has no ground truth (a phantom run is needed)")
    return dm, truth, dataset.ids


def ablate(run: Path, structures, variants, n_subjects: int | None, max_iter: int,
           tol_mm: float = 0.02) -> list[dict]:
    from kneefm.correspondence.deformation_fit import fit_smooth_deformation
    from kneefm.correspondence.refine import sample_cell_areas, sample_vertices
    from kneefm.runs.deep_fmap import load_deep_fmap_matcher

    dm, truth, ids = load_run(run, structures)
    tid = dm.template_id
    subjects = [s for s in ids if s != tid][:n_subjects]
    rows = []
    for S in structures:
        template = dm.shapes[(tid, S)]
        matcher = load_deep_fmap_matcher(run / "checkpoints" / S / "best.ckpt")
        matcher.deform_basis = None                       # the map alone; the variants fit from it
        samples = sample_vertices(template, 1000)
        weights = sample_cell_areas(template, samples)
        stats = {v: {"mean": [], "p90": [], "iters": [], "s": []} for v in variants}
        for sid in subjects:
            subject = dm.shapes[(sid, S)]
            result = matcher.match(template, subject)
            true = truth.map_points(template.verts, tid, sid)
            T = result.extras["transform"]
            for v in variants:
                kind, params = parse_variant(v)
                t0 = time.perf_counter()
                iters = 0
                if kind == "none":
                    points = result.registered_points(subject)
                elif kind == "oracle":
                    x = template.verts @ T[:3, :3].T + T[:3, 3]
                    B = template.evecs[:, :params[0]]
                    points = x + B @ (B.T @ (template.vertex_areas[:, None] * (true - x)))
                else:
                    m, w, mu, term = params
                    fit = fit_smooth_deformation(template, subject, subject.verts[result.t2s], T, m, w, max_iter,
                                                 tol_mm, mu, samples, weights, data_term=term)
                    points, iters = fit.surface.positions(subject.verts, subject.faces), fit.iterations
                e = np.linalg.norm(points - true, axis=1)
                for key, value in (("mean", e.mean()), ("p90", np.percentile(e, 90)), ("iters", iters),
                                   ("s", time.perf_counter() - t0)):
                    stats[v][key].append(value)
        for v in variants:
            rows.append({"structure": S, "variant": v, **{k: float(np.mean(x)) for k, x in stats[v].items()}})
            r = rows[-1]
            print(f"{S:4s} {v:16s} {r['mean']:.3f} / {r['p90']:.3f} mm  {r['iters']:.1f} it  {r['s']:.3f} s",
                  flush=True)
    return rows


def markdown(rows: list[dict], structures, variants) -> str:
    lines = ["| variant ([term:]m:w:mu) | " + " | ".join(structures) + " | iterations | s / pair |",
             "|---|" + "---|" * (len(structures) + 2)]
    for v in variants:
        cells = [next(r for r in rows if r["structure"] == S and r["variant"] == v) for S in structures]
        lines.append(f"| {v} | " + " | ".join(f"{c['mean']:.2f} / {c['p90']:.2f}" for c in cells)
                     + f" | {np.mean([c['iters'] for c in cells]):.1f} | {np.mean([c['s'] for c in cells]):.3f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path, help="a deep_fmap run folder (with checkpoints/<S>/best.ckpt)")
    parser.add_argument("--structures", nargs="+", default=["FB", "TB", "FC", "TCM", "TCL"])
    parser.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS))
    parser.add_argument("--n-subjects", type=int, default=None, help="the first n subjects (default: all)")
    parser.add_argument("--max-iter", type=int, default=50)
    parser.add_argument("--tol", type=float, default=0.02, help="stop at this RMS change of the deformation, mm")
    args = parser.parse_args(argv)
    for v in args.variants:
        parse_variant(v)
    missing = [S for S in args.structures if not (args.run / "checkpoints" / S / "best.ckpt").is_file()]
    if missing:
        raise SystemExit(f"{args.run}: no deep_fmap checkpoint for {missing} (checkpoints/<S>/best.ckpt)")
    rows = ablate(args.run, args.structures, args.variants, args.n_subjects, args.max_iter, args.tol)
    out = ROOT / "experiments" / "outputs" / "deformation_fit_ablation.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    text = markdown(rows, args.structures, args.variants)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(f"Run: {args.run}\n\n{text}")
    tmp.replace(out)
    print(text)


if __name__ == "__main__":
    main()
