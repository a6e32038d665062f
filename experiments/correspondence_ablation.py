"""Correspondence ablation: which extractor, inputs, loss and test-time adaptation make the learned map.

One factor at a time around the ``deep_fmap`` default (DiffusionNet on xyz + normals + WKS,
unsupervised ULRSSM loss, no test-time adaptation), with FMNet's extractors (residual MLP, the
paper's, and EdgeConv, both on SHOT with the soft error) and the classical methods as
references. A full factorial design would cost ~50 trainings per structure; one factor at a time
costs one training per row and still isolates each choice's effect.

Every row is a ``train.py`` run on the same phantom (``structure=all``; a cached registration is
reused, so re-running the script is cheap). From each run's ``metrics.json``, per structure: mean
and 90th-percentile error (mm), flip rate (share of subjects whose map has more than 25 % of the
template vertices over 10 mm from their true match), seconds per pair; and the training time.

    python experiments/correspondence_ablation.py                    # default phantom (60 subjects)
    python experiments/correspondence_ablation.py --quick            # 20 subjects, 150 training steps
    python experiments/correspondence_ablation.py --rows deep_fmap deep_fmap_tta5 -- data.plate_variation=realistic

Output: ``experiments/outputs/correspondence_ablation/ablation.{md,csv}`` (``--out``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

try:
    from experiments import common as C
except ImportError:
    import common as C

from kneefm.structures import STRUCTURES

#: row name -> (what it tests, train.py overrides)
ROWS: dict[str, tuple[str, list[str]]] = {
    "icp": ("rigid ICP (reference)", ["method=icp"]),
    "fm_optimization": ("Stiefel functional map on SHOT (reference)", ["method=fm_optimization"]),
    "fmnet_resmlp": ("FMNet, residual MLP on SHOT, soft error on ICP pseudo-GT (the paper)", ["method=fmnet"]),
    "fmnet_edgeconv": ("FMNet, EdgeConv on SHOT, soft error", ["method=fmnet", "model/extractor=edgeconv"]),
    "deep_fmap": ("DiffusionNet, xyz+normals+WKS, unsupervised (default)", ["method=deep_fmap"]),
    "deep_fmap_wks": ("... inputs WKS only (intrinsic)", ["method=deep_fmap", "model.inputs=[wks]"]),
    "deep_fmap_shot": ("... inputs xyz+normals+WKS+SHOT",
                       ["method=deep_fmap", "model.inputs=[xyz,normals,wks,shot]"]),
    "deep_fmap_soft_error": ("... soft error on ICP pseudo-GT instead", ["method=deep_fmap", "model.loss=soft_error"]),
    "deep_fmap_both": ("... unsupervised + soft error", ["method=deep_fmap", "model.loss=both"]),
    "deep_fmap_fmap": ("... initial map from the network's fmap, not feature NN",
                       ["method=deep_fmap", "model.pointmap=fmap"]),
    "deep_fmap_partial": ("... partial-map terms for pairs with area ratio < 0.8",
                          ["method=deep_fmap", "model.partial_area_ratio=0.8"]),
    "deep_fmap_tta5": ("... 5 steps of test-time adaptation per pair", ["method=deep_fmap", "model.tta_steps=5"]),
}
QUICK = ["data.n_subjects=20", "trainer.max_steps=150"]
#: --quick's settings of the learned rows only (a classical method's config has no ``model``)
QUICK_LEARNED = ["model.n_train_subjects=14"]


def quick_overrides(name: str) -> list[str]:
    """--quick's overrides for row ``name``."""
    learned = any(o in ("method=fmnet", "method=deep_fmap") for o in ROWS[name][1])
    return QUICK + (QUICK_LEARNED if learned else [])


def run_row(name: str, overrides: list[str], args) -> tuple[Path | None, float]:
    """``train.py`` for one row; returns (its run directory, wall seconds)."""
    tag = f"ablation_{name}"
    cmd = [sys.executable, str(C.ROOT / "train.py"), *ROWS[name][1], "structure=all", "callbacks.ssm=null",
           f"task_name={tag}", f"paths.log_dir={args.logs}", *(quick_overrides(name) if args.quick else []), *overrides]
    t0 = time.perf_counter()
    rc = subprocess.call(cmd, cwd=C.ROOT)
    seconds = time.perf_counter() - t0
    runs = sorted((Path(args.logs) / "runs" / tag).glob("*/metrics.json"))
    if rc or not runs:
        C.log.warning("row %s failed (exit %s)", name, rc)
        return None, seconds
    return runs[-1].parent, seconds


def table_rows(name: str, run_dir: Path, seconds: float) -> list[dict]:
    """One row per structure (and the mean over structures) from a run's metrics.json."""
    test = json.loads((run_dir / "metrics.json").read_text())["test"]
    out = []
    for s in (*STRUCTURES, "mean"):
        m = test.get(s, {}) if s != "mean" else {k: v for k, v in test.items() if not isinstance(v, dict)}
        out.append({"row": name, "structure": s, "mean_mm": m.get("error_mean_mm", float("nan")),
                    "p90_mm": m.get("error_p90_mm", float("nan")), "flip_rate": m.get("flip_rate", float("nan")),
                    "s_per_pair": m.get("time_per_pair_s", float("nan")), "run_s": seconds})
    return out


def pivot(rows: list[dict], value: str) -> list[dict]:
    """Rows x structures table of one value."""
    names = list(dict.fromkeys(r["row"] for r in rows))
    table = []
    for n in names:
        entry = {"row": n, "what": ROWS[n][0]}
        for r in rows:
            if r["row"] == n:
                entry[r["structure"]] = r[value]
        table.append(entry)
    return table


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rows", nargs="*", default=list(ROWS), choices=list(ROWS))
    p.add_argument("--quick", action="store_true", help=f"overrides {QUICK} (learned rows also {QUICK_LEARNED})")
    p.add_argument("--logs", default=str(C.ROOT / "logs"))
    p.add_argument("--out", default=str(C.ROOT / "experiments" / "outputs" / "correspondence_ablation"))
    p.add_argument("overrides", nargs="*", help="extra train.py overrides for every row (after --)")
    args = p.parse_args(argv)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    rows = []
    for k, name in enumerate(args.rows, 1):
        print(f"[{k}/{len(args.rows)}] {name}: {ROWS[name][0]}", flush=True)
        run_dir, seconds = run_row(name, args.overrides, args)
        if run_dir is not None:
            rows += table_rows(name, run_dir, seconds)
    out = Path(args.out)
    C.write_table(out, "ablation_long", rows)
    parts = []
    for value, title in (("mean_mm", "mean error (mm)"), ("p90_mm", "90th percentile (mm)"),
                         ("flip_rate", "flip rate"), ("s_per_pair", "seconds per pair")):
        parts.append(C.write_table(out, f"ablation_{value}", pivot(rows, value), f"Ablation: {title}").read_text())
    (out / "ablation.md").write_text("\n".join(parts))
    print("\n".join(parts))


if __name__ == "__main__":
    main()
