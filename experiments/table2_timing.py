"""Table 2: time per correspondence pair of each method (from the runs' metrics.json).

``time_per_pair_s`` is measured by the correspondence run per structure (template -> subject,
test pairs); the knee-complex time is the sum over the five structures.

    python experiments/table2_timing.py [--data-root D] [--runs ...]
"""

from __future__ import annotations

import json
from pathlib import Path

try:
    from experiments import common as C
except ImportError:
    import common as C

from kneefm.structures import STRUCTURES

PAPER_S = {"icp": 0.36, "fm_procrustes": 1.75, "fm_optimization": 13.11, "fmnet": 2.74}


def timing_rows(metrics_by_method: dict[str, dict]) -> list[dict]:
    """One row per method: per-structure seconds per pair and their sum."""
    rows = []
    for method, met in metrics_by_method.items():
        test = met.get("test", {})
        row = {"method": C.METHOD_LABELS.get(method, method)}
        total = 0.0
        for s in STRUCTURES:
            t = test.get(s, {}).get("time_per_pair_s") if isinstance(test.get(s), dict) else None
            row[s] = float("nan") if t is None else float(t)
            total += 0.0 if t is None else float(t)
        row["knee complex (sum)"] = total
        row["paper (s)"] = PAPER_S.get(method, float("nan"))
        rows.append(row)
    return rows


def main(argv=None):
    args = C.finish_args(C.parser("table2_timing", __doc__).parse_args(argv))
    runs = C.resolve_runs(args)
    metrics = {}
    for m, p in runs.items():
        f = Path(p).parent / "metrics.json"
        metrics[m] = json.loads(f.read_text()) if f.exists() else {}
    C.write_table(args.out, "table2_timing", timing_rows(metrics), "Table 2: seconds per correspondence pair")


if __name__ == "__main__":
    main()
