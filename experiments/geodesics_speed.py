"""Old (potpourri3d, one source at a time) vs new (block heat method) anchor geodesics, interleaved.

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=. .venv/bin/python experiments/geodesics_speed.py

Times are CPU seconds of this process (time.process_time: the machine is shared), best of
--repeat, for 1000 farthest-point anchors on phantom FC and FB shapes (4K vertices).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    import potpourri3d as pp3d

    from kneefm.data.folder import LabelMapFolder
    from kneefm.data.phantom import PhantomConfig, generate_phantom
    from kneefm.geometry.geodesics import GeodesicSolver
    from kneefm.geometry.pipeline import ShapeParams, compute_shape
    from kneefm.models.pairs import farthest_point_anchors

    root = Path(tempfile.mkdtemp()) / "phantom"
    generate_phantom(root, PhantomConfig(n_subjects=1, seed=0, n_jobs=1))
    ds = LabelMapFolder(root)

    def old(v, f, a):
        s = pp3d.MeshHeatMethodDistanceSolver(v, f)
        return np.stack([s.compute_distance(int(i)) for i in a])

    def new(v, f, a):
        return GeodesicSolver(v, f).distances(a)

    for structure in ("FC", "FB"):
        shape = compute_shape(ds, ds.ids[0], structure, ShapeParams())
        v, f = np.asarray(shape.verts, float), np.asarray(shape.faces, np.int64)
        a = farthest_point_anchors(v, 1000, 0)
        best = {"old": np.inf, "new": np.inf}
        for _ in range(args.repeat):
            for name, fn in (("old", old), ("new", new)):
                t = time.process_time()
                d = fn(v, f, a)
                best[name] = min(best[name], time.process_time() - t)
                if name == "old":
                    ref = d
                else:
                    out = d
        rel = np.abs(out - ref) / ref.max()
        print(f"{structure} ({len(v)} verts, 1000 anchors): potpourri3d {best['old']:.3f} s, "
              f"block heat method {best['new']:.3f} s, speed-up {best['old'] / best['new']:.1f}x; "
              f"|new - old| / max: mean {rel.mean():.2e}, max {rel.max():.2e}")


if __name__ == "__main__":
    main()
