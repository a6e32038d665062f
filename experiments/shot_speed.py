"""Previous vs current SHOT-352 (kneefm issue 13), interleaved, on phantom shapes.

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=. .venv/bin/python experiments/shot_speed.py [--subjects 1] [--repeat 3]

Times are CPU seconds of this process (time.process_time: the machine is shared), best of
--repeat, old and new run alternately, for the FB/TB/FC/TCM/TCL shapes (about 4K vertices) of a
phantom with --subjects subjects, at the default radius (10 % of sqrt(area)). The previous
implementation is the reference kept in tests/descriptors/test_descriptors_shot.py. Also prints
max |new - old| over all descriptor entries (both L2-normalised, float32).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

STRUCTURES = ("FB", "TB", "FC", "TCM", "TCL")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--subjects", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--area-weighted", action="store_true")
    args = ap.parse_args()

    from kneefm.data.folder import LabelMapFolder
    from kneefm.data.phantom import PhantomConfig, generate_phantom
    from kneefm.descriptors import shot
    from kneefm.descriptors.neighbourhoods import radius_neighbours, support_radius
    from kneefm.geometry.pipeline import ShapeParams, compute_shape
    from tests.descriptors.test_descriptors_shot import legacy_shot

    root = Path(tempfile.mkdtemp()) / "phantom"
    generate_phantom(root, PhantomConfig(n_subjects=args.subjects, seed=0, n_jobs=1))
    ds = LabelMapFolder(root)
    total = {"old": 0.0, "new": 0.0}
    worst = 0.0
    for sid in ds.ids:
        for structure in STRUCTURES:
            shape = compute_shape(ds, sid, structure, ShapeParams())
            n_pairs = len(radius_neighbours(np.asarray(shape.verts, float), support_radius(shape))[1])
            best = {"old": np.inf, "new": np.inf}
            out = {}
            for _ in range(args.repeat):
                for name, fn in (("old", legacy_shot), ("new", shot)):
                    t = time.process_time()
                    out[name] = fn(shape, area_weighted=args.area_weighted)
                    best[name] = min(best[name], time.process_time() - t)
            diff = float(np.abs(out["new"] - out["old"]).max())
            worst = max(worst, diff)
            for k in total:
                total[k] += best[k]
            print(f"{sid} {structure:3s} ({shape.n_verts} verts, {n_pairs} pairs): old {best['old']:.3f} s, "
                  f"new {best['new']:.3f} s, speed-up {best['old'] / best['new']:.1f}x; max |new - old| {diff:.1e}")
    print(f"all: old {total['old']:.2f} s, new {total['new']:.2f} s, speed-up {total['old'] / total['new']:.1f}x; "
          f"max |new - old| {worst:.1e}")


if __name__ == "__main__":
    main()
