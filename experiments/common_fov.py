"""Bones whole or cut to the images' common field of view, compared on the template vertices both keep.

    python train.py -m method=icp,fm_optimization,deep_fmap structure=FB,TB callbacks.ssm=null \\
        shape.common_fov_margin_mm=null,3
    python experiments/common_fov.py logs/multirun/<date>/<time>     # any folders holding those runs

For every (method, structure) that has a whole run and a cut run (``shape.common_fov_margin_mm``
set) among the run folders under the given folders, on the phantom's ground truth (mean / p90 mm
over every subject's template vertices but the template's own, from ``registered.npz``):

- ``whole``: the whole run over every template vertex (what its ``metrics.json`` reports);
- ``whole, kept vertices``: the whole run over the template vertices the cut run keeps;
- ``cut``: the cut run over the same vertices;

and the share of the template's vertices the cut keeps. The middle column against the last is
the like-for-like comparison: the same anatomy scored, with and without the cut shaft in the
shapes the method matched. Writes ``experiments/outputs/common_fov.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def find_runs(folders: list[Path]) -> dict[tuple[str, str, bool], Path]:
    """``(method, structure, cut) -> run folder`` for every run under ``folders`` (the newest wins)."""
    runs = {}
    for folder in folders:
        for metrics in sorted(Path(folder).rglob("metrics.json")):
            run = metrics.parent
            cfg = OmegaConf.load(run / ".hydra" / "config.yaml")
            cut = cfg.shape.get("common_fov_margin_mm") is not None
            for s in cfg.structure.structures:
                runs[(str(cfg.method.name), str(s), cut)] = run
    return runs


def run_errors(run: Path, structure: str) -> tuple[np.ndarray, np.ndarray]:
    """The template's vertices (n, 3) and every other subject's per-vertex error (m, n) mm."""
    from kneefm.data.phantom.ground_truth import PhantomGroundTruth

    cfg = OmegaConf.load(run / ".hydra" / "config.yaml")
    gt = PhantomGroundTruth(cfg.data.root)
    reg = np.load(run / "registered.npz")
    ids = [str(i) for i in reg["subject_ids"]]
    template_id = str(reg["template_id"])
    points = reg[f"{structure}_points"].astype(np.float64)
    template = points[ids.index(template_id)]
    errors = [np.linalg.norm(points[k] - gt.map_points(template, template_id, sid), axis=1)
              for k, sid in enumerate(ids) if sid != template_id]
    return template, np.stack(errors)


def summary(errors: np.ndarray) -> str:
    return f"{errors.mean():.2f} / {np.percentile(errors, 90):.2f}"


def compare(runs: dict[tuple[str, str, bool], Path]) -> list[dict]:
    rows = []
    for (method, structure, cut), cut_run in sorted(runs.items()):
        if not cut or (method, structure, False) not in runs:
            continue
        whole_verts, whole_err = run_errors(runs[(method, structure, False)], structure)
        cut_verts, cut_err = run_errors(cut_run, structure)
        distance, index = cKDTree(whole_verts).query(cut_verts)
        if distance.max() > 1e-3:
            raise SystemExit(f"{method} {structure}: the cut template is not part of the whole one "
                             f"(a vertex {distance.max():.3f} mm away): were both runs on the same template?")
        rows.append({"method": method, "structure": structure, "kept": len(cut_verts) / len(whole_verts),
                     "whole": summary(whole_err), "whole_kept": summary(whole_err[:, index]),
                     "cut": summary(cut_err), "cut_mean": float(cut_err.mean()),
                     "whole_kept_mean": float(whole_err[:, index].mean())})
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| method | structure | template kept | whole | whole, kept vertices | cut | cut / whole (kept) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['method']} | {r['structure']} | {100 * r['kept']:.0f} % | {r['whole']} | {r['whole_kept']} "
                     f"| {r['cut']} | {r['cut_mean'] / r['whole_kept_mean']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("folders", nargs="+", type=Path, help="folders holding the whole and cut runs")
    p.add_argument("--out", type=Path, default=ROOT / "experiments" / "outputs" / "common_fov.md")
    args = p.parse_args(argv)
    rows = compare(find_runs(args.folders))
    if not rows:
        raise SystemExit("no (method, structure) with both a whole and a cut run under " +
                         ", ".join(map(str, args.folders)))
    text = "Mean / p90 error (mm) against the phantom's ground truth, every subject but the template\n\n" + table(rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    (args.out.with_suffix(".json")).write_text(json.dumps(rows, indent=1))
    print(text)


if __name__ == "__main__":
    main()
