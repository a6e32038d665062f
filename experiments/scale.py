"""How a run's cost grows with the number of subjects: wall time and peak memory per stage.

    python experiments/scale.py                                   # n = 60 120 250 507, FMNet, structure=all
    python experiments/scale.py --n 60 120 --overrides trainer.max_steps=100
    python experiments/scale.py --n 6 8 --overrides shape.target_faces=1500 ...   # a smoke test
    python experiments/scale.py --n 507 --merge          # add a size to an earlier report (same settings)

For every n: ``train.py method=fmnet structure=all data.n_subjects=<n> n_jobs=<--n-jobs>`` (plus
``--overrides``) as a subprocess, with a cold cache and fresh log folder (``<workdir>/n<n>/``;
the phantom of n subjects is generated once into ``<workdir>/phantoms`` and kept: generating it
is not part of the pipeline, and its stage is reported apart). Each stage's start, end and
duration come from the run's own log lines and its peak memory from samples of the run's process
tree, workers included (:mod:`experiments.run_stages`): the benchmark times what a run does.

Writes into ``--out`` (default ``experiments/outputs/scale/``): ``scale.json`` (every run, stage
and sample summary; the fitted slopes; the targets and whether they are met), ``scale.csv`` (one
row per n and stage) and ``scale.png`` (log-log cost against n per stage, with the slope of a
least-squares line through each: 1 = linear). Targets (issue 13, 2 cores): n = 507 in <= 45 min
end to end and <= 8 GB peak; every stage linear in n (slope <= 1.2 here) except the ICP
pseudo-ground-truth pairs, capped by design (``model.n_train_subjects``, ``model.max_train_pairs``:
slope ~0).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from experiments.run_stages import RunRecord, newest_run_dir, run_train  # noqa: E402

TARGET_TOTAL_S = 45 * 60
TARGET_PEAK_MB = 8 * 1024
TARGET_N = 507
LINEAR_SLOPE = 1.2                  # a stage is "linear" when its fitted slope is at most this
CAPPED = ("pseudo-GT pairs",)       # stages whose cost must not grow with n (slope <= CAPPED_SLOPE)
CAPPED_SLOPE = 0.5
#: the stage of the phantom (data, not pipeline): reported, not in the pipeline's time
DATA_STAGES = ("phantom",)


def stage_table(record: RunRecord) -> dict[str, dict]:
    """Per kind of stage (:func:`experiments.run_stages.stage_key`): seconds (summed over its
    occurrences, e.g. one per structure), occurrences, items and peak memory (MB); top-level
    stages only (a nested one, such as the matching inside the mapping, is listed with
    ``nested: true`` and not added to the totals)."""
    table: dict[str, dict] = {}
    for s in record.stages:
        row = table.setdefault(s.key, {"seconds": 0.0, "count": 0, "items": 0, "peak_rss_mb": None,
                                       "peak_pss_mb": None, "nested": s.parent is not None})
        row["seconds"] += s.wall_s if s.wall_s is not None else 0.0
        row["count"] += 1
        row["items"] += s.items or 0
        for k in ("peak_rss_mb", "peak_pss_mb"):
            v = getattr(s, k)
            if v is not None:
                row[k] = v if row[k] is None else max(row[k], v)
    top = sum(row["seconds"] for row in table.values() if not row["nested"])
    data = sum(table[k]["seconds"] for k in DATA_STAGES if k in table)
    table["other"] = {"seconds": max(0.0, record.wall_s - top), "count": 1, "items": 0, "peak_rss_mb": None,
                      "peak_pss_mb": None, "nested": False,
                      "note": "outside any stage: start-up, imports, template choice, writing outputs"}
    table["pipeline"] = {"seconds": record.wall_s - data, "count": 1, "items": 0, "peak_rss_mb": record.peak_rss_mb,
                         "peak_pss_mb": record.peak_pss_mb, "nested": False,
                         "note": "the whole run less the phantom's generation"}
    return table


def slope(ns: list[int], seconds: list[float]) -> float | None:
    """Least-squares slope of log(seconds) against log(n) (1: linear); None with < 2 usable points."""
    pts = [(math.log(n), math.log(t)) for n, t in zip(ns, seconds) if t and t > 0]
    if len({x for x, _ in pts}) < 2:
        return None
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


def fit_slopes(runs: list[dict]) -> dict[str, float | None]:
    keys = sorted({k for r in runs for k in r["stages"]})
    out = {}
    for k in keys:
        ns = [r["n"] for r in runs if k in r["stages"]]
        out[k] = slope(ns, [r["stages"][k]["seconds"] for r in runs if k in r["stages"]])
    return out


def check_targets(runs: list[dict], slopes: dict[str, float | None]) -> dict:
    """The issue's targets, each with the measured value and whether it is met (None: not measured)."""
    big = next((r for r in runs if r["n"] == TARGET_N), None)
    out = {"n507_pipeline_s": {"target": f"<= {TARGET_TOTAL_S} s", "value": None, "met": None},
           "n507_peak_mb": {"target": f"<= {TARGET_PEAK_MB} MB (PSS where measured, else RSS)", "value": None,
                            "met": None}}
    if big is not None:
        total = big["stages"]["pipeline"]["seconds"]
        peak = big["peak_pss_mb"] if big["peak_pss_mb"] is not None else big["peak_rss_mb"]
        out["n507_pipeline_s"].update(value=total, met=bool(big["returncode"] == 0 and total <= TARGET_TOTAL_S))
        out["n507_peak_mb"].update(value=peak, met=bool(peak <= TARGET_PEAK_MB))
    for key, value in slopes.items():
        if key in ("other",) or key in DATA_STAGES:
            continue
        bound = CAPPED_SLOPE if key in CAPPED else LINEAR_SLOPE
        out[f"slope {key}"] = {"target": f"<= {bound}", "value": value,
                               "met": None if value is None else bool(value <= bound)}
    return out


def plot(runs: list[dict], slopes: dict[str, float | None], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, axm) = plt.subplots(1, 2, figsize=(14, 5.5), gridspec_kw={"width_ratios": [3, 2]})
    keys = [k for k in slopes if slopes[k] is not None and k != "other"]
    for k in keys:
        ns = [r["n"] for r in runs if k in r["stages"] and r["stages"][k]["seconds"] > 0]
        ts = [r["stages"][k]["seconds"] for r in runs if k in r["stages"] and r["stages"][k]["seconds"] > 0]
        nested = any(r["stages"][k].get("nested") for r in runs if k in r["stages"])
        style = "k-" if k == "pipeline" else "o--" if nested else "o-"
        ax.plot(ns, ts, style, label=f"{k}{' (inside mapping)' if nested else ''}, slope {slopes[k]:.2f}",
                lw=2 if k == "pipeline" else 1)
    ns = [r["n"] for r in runs]
    if ns:
        ref = np.array([min(ns), max(ns)], float)
        ax.plot(ref, ref / ref[0] * 10, ":", color="grey", label="slope 1 (linear)")
    ax.axhline(TARGET_TOTAL_S, color="r", ls="--", lw=0.8, label="target, n=507 (45 min)")
    ax.set(xscale="log", yscale="log", xlabel="subjects n", ylabel="wall time (s)", title="cost per stage")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axm.plot(ns, [r["peak_rss_mb"] / 1024 for r in runs], "o-", label="peak RSS (process tree)")
    if all(r["peak_pss_mb"] is not None for r in runs):
        axm.plot(ns, [r["peak_pss_mb"] / 1024 for r in runs], "s-", label="peak PSS (process tree)")
    axm.axhline(TARGET_PEAK_MB / 1024, color="r", ls="--", lw=0.8, label="target (8 GB)")
    axm.set(xscale="log", xlabel="subjects n", ylabel="GB", title="peak memory")
    axm.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_csv(runs: list[dict], path: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["n", "stage", "seconds", "count", "items", "peak_rss_mb", "peak_pss_mb", "nested"])
        for r in runs:
            for k, row in r["stages"].items():
                w.writerow([r["n"], k, f"{row['seconds']:.3f}", row["count"], row["items"],
                            "" if row["peak_rss_mb"] is None else f"{row['peak_rss_mb']:.0f}",
                            "" if row["peak_pss_mb"] is None else f"{row['peak_pss_mb']:.0f}", int(row["nested"])])


def run_one(n: int, args) -> dict:
    work = Path(args.workdir) / f"n{n}"
    if work.exists():
        shutil.rmtree(work)                                  # cold cache, fresh logs
    overrides = [f"method={args.method}", f"structure={args.structure}", f"data.n_subjects={n}",
                 f"n_jobs={args.n_jobs}",
                 f"paths.data_dir={Path(args.workdir) / 'phantoms'}", f"paths.cache_dir={work / 'cache'}",
                 f"paths.log_dir={work / 'logs'}", *args.overrides]
    print(f"n={n}: python train.py {' '.join(overrides)}", flush=True)
    record = run_train(overrides, work / "train.log", env={"OMP_NUM_THREADS": str(args.omp_threads)}
                       if args.omp_threads else None, sample_s=args.sample_s, timeout_s=args.timeout_s)
    stages = stage_table(record)
    run_dir = newest_run_dir(work / "logs", f"{args.method}_{args.structure}")
    out = {"n": n, "returncode": record.returncode, "wall_s": record.wall_s, "peak_rss_mb": record.peak_rss_mb,
           "peak_pss_mb": record.peak_pss_mb, "stages": stages, "log": record.log_path,
           "run_dir": str(run_dir) if run_dir else None, "command": record.command,
           "stage_lines": [s.as_dict() for s in record.stages]}
    status = "ok" if record.returncode == 0 else f"FAILED (exit {record.returncode}, see {record.log_path})"
    print(f"n={n}: {status}, {record.wall_s:.1f} s, peak RSS {record.peak_rss_mb:.0f} MB"
          + (f", PSS {record.peak_pss_mb:.0f} MB" if record.peak_pss_mb is not None else ""), flush=True)
    for k, row in stages.items():
        print(f"    {k:<20s} {row['seconds']:9.2f} s  x{row['count']}" + ("  (nested)" if row["nested"] else ""))
    return out


def earlier_runs(path: Path, args) -> list[dict]:
    """The runs of an earlier ``scale.json`` for ``--merge``; none if there is no such file. A
    report of another method, structure, worker count or overrides is refused: its costs are not
    comparable."""
    if not path.is_file():
        return []
    report = json.loads(path.read_text())
    mine = {"method": args.method, "structure": args.structure, "n_jobs": args.n_jobs, "overrides": args.overrides}
    theirs = {k: report.get(k) for k in mine}
    if theirs != mine:
        raise SystemExit(f"--merge: {path} was measured with {theirs}, this invocation is {mine}; "
                         "use another --out")
    return list(report["runs"])


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(prog="experiments/scale.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", nargs="+", type=int, default=[60, 120, 250, 507], help="phantom sizes (subjects)")
    p.add_argument("--method", default="fmnet")
    p.add_argument("--structure", default="all", help="train.py structure (all: the issue's pipeline)")
    p.add_argument("--n-jobs", type=int, default=2, help="train.py n_jobs (workers)")
    p.add_argument("--overrides", nargs="*", default=[], help="more train.py overrides, passed through")
    p.add_argument("--workdir", default=None, help="phantoms, caches and logs (default <out>/work)")
    p.add_argument("--out", default=str(ROOT / "experiments" / "outputs" / "scale"))
    p.add_argument("--sample-s", type=float, default=0.5, help="memory sampling interval (s)")
    p.add_argument("--timeout-s", type=float, default=None, help="stop a run after this many seconds")
    p.add_argument("--omp-threads", type=int, default=None, help="OMP_NUM_THREADS of the run (default: unset)")
    p.add_argument("--merge", action="store_true",
                   help="keep the runs of <out>/scale.json at other n (same method, structure, n_jobs and "
                        "overrides): sizes can be measured one invocation at a time")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    args.workdir = args.workdir or str(out / "work")
    kept = earlier_runs(out / "scale.json", args) if args.merge else []
    new_runs = [run_one(n, args) for n in sorted(set(args.n))]
    runs = sorted([r for r in kept if r["n"] not in set(args.n)] + new_runs, key=lambda r: r["n"])
    ok = [r for r in runs if r["returncode"] == 0]
    slopes = fit_slopes(ok)
    report = {"method": args.method, "structure": args.structure, "n_jobs": args.n_jobs, "overrides": args.overrides,
              "runs": runs, "slopes": slopes, "targets": check_targets(runs, slopes)}
    (out / "scale.json").write_text(json.dumps(report, indent=1))
    write_csv(runs, out / "scale.csv")
    plot(ok, slopes, out / "scale.png")
    print("slopes (log cost / log n): " + ", ".join(f"{k} {v:.2f}" for k, v in slopes.items() if v is not None))
    for k, t in report["targets"].items():
        print(f"  {k}: {t['value']} (target {t['target']}) -> {t['met']}")
    print(f"wrote {out / 'scale.json'}, {out / 'scale.csv'}, {out / 'scale.png'}")
    return report


if __name__ == "__main__":
    main()
