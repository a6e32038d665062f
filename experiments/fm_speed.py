"""Functional-map matching per pair, previous vs current code, interleaved (kneefm issue 13).

    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 PYTHONPATH=. .venv/bin/python experiments/fm_speed.py \
        [--subjects 9] [--repeat 3] [--accuracy] [--methods fm_procrustes fm_optimization fmnet]
        [--phantom DIR --cache FILE.pkl]   # reuse a phantom and its shapes between runs

The previous code is a committed one: ``kneefm/correspondence/{pointmap,refine}.py`` read from
``git show <--baseline, default HEAD>:...`` (once this change is committed, pass the commit before it) and executed as separate modules (no copy kept in the tree); the matchers'
``refine`` is switched between the two for each timed call. FMNet's previous path is the plain
``extractor(feat)`` forward under ``torch.no_grad`` (BatchNorm not folded). The network is
untrained (seed 0) with random BatchNorm running statistics, so its accuracy means nothing; only
old-vs-new agreement does. Threads: one BLAS / torch thread, as in a run's worker process.

Speed: per method and structure, the pair phantom_000 -> phantom_001, old and new alternately,
best of ``--repeat`` CPU seconds of this process (``time.process_time``, one thread: the machine
is shared, and wall clock under that load varied 3-5x between identical calls; the ratio is the
number to read). ``--accuracy``: template phantom_000 to the next 8 subjects per
structure, mean Euclidean error (mm) against the phantom's ground truth, old and new, and how
many template vertices got a different subject vertex.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np

STRUCTURES = ("FB", "TB", "FC", "TCM", "TCL")
ROOT = Path(__file__).resolve().parents[1]


def committed_module(path: str, name: str, replace: dict[str, types.ModuleType] | None = None,
                     rev: str = "HEAD") -> types.ModuleType:
    """Module ``name`` executed from ``git show rev:path``; ``replace`` maps module names that its
    imports should resolve to other (committed) modules."""
    source = subprocess.run(["git", "show", f"{rev}:{path}"], cwd=ROOT, check=True, capture_output=True,
                            text=True).stdout
    module = types.ModuleType(name)
    module.__file__ = str(ROOT / path)
    saved = {k: sys.modules.get(k) for k in (replace or {})}
    sys.modules.update(replace or {})
    sys.modules[name] = module
    try:
        exec(compile(source, f"HEAD:{path}", "exec"), module.__dict__)
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    return module


def old_refine_module(rev: str = "HEAD") -> types.ModuleType:
    old_pm = committed_module("kneefm/correspondence/pointmap.py", "_old_pointmap", rev=rev)
    return committed_module("kneefm/correspondence/refine.py", "_old_refine",
                            {"kneefm.correspondence.pointmap": old_pm}, rev=rev)


def build_data(n_subjects: int, root: Path | None = None, cache: Path | None = None):
    """Subject ids, ``{(id, structure): (Shape, SHOT)}`` and the ground truth of a phantom of
    ``n_subjects`` (generated in a temporary folder unless ``root`` holds one); ``cache``: a pickle
    of the shapes and descriptors, written on the first use."""
    import pickle

    from kneefm.data.folder import LabelMapFolder
    from kneefm.data.phantom import PhantomConfig, PhantomGroundTruth, generate_phantom
    from kneefm.descriptors import compute_descriptor
    from kneefm.geometry.pipeline import ShapeParams, compute_shape

    root = root or Path(tempfile.mkdtemp()) / "phantom"
    if not root.exists():
        generate_phantom(root, PhantomConfig(n_subjects=n_subjects, seed=0, n_jobs=1))
    ds = LabelMapFolder(root)
    if cache is not None and cache.exists():
        data = pickle.loads(cache.read_bytes())
    else:
        data = {}
        for sid in ds.ids:
            for s in STRUCTURES:
                shape = compute_shape(ds, sid, s, ShapeParams())
                data[(sid, s)] = (shape, compute_descriptor("shot", shape))
        if cache is not None:
            cache.write_bytes(pickle.dumps(data))
    return ds.ids, data, PhantomGroundTruth(root)


def make_net(in_dim: int):
    import torch

    from kneefm.models.fmnet import FMNet

    torch.manual_seed(0)
    net = FMNet("resmlp", {"in_dim": in_dim, "width": 352, "n_blocks": 7})
    g = torch.Generator().manual_seed(1)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.copy_(0.1 * torch.randn(m.num_features, generator=g))
            m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
    return net.eval()


def old_refined_descriptors(self, shape, descriptor):
    """The previous FMNetMatcher.refined_descriptors: the plain forward under no_grad."""
    import torch

    from kneefm.models.pairs import shape_tensors

    with torch.no_grad():
        t = shape_tensors(shape, descriptor, min(self.k, shape.k))
        return self.net.extractor(t["feat"], None).double().numpy()


class Versions:
    """Switches the matchers between the previous and the current refinement / FMNet forward."""

    def __init__(self, rev: str = "HEAD"):
        from kneefm.correspondence import matchers
        from kneefm.models.matcher import FMNetMatcher

        self.matchers, self.fmnet = matchers, FMNetMatcher
        self.new = (matchers.refine, FMNetMatcher.refined_descriptors)
        self.old = (old_refine_module(rev).refine, old_refined_descriptors)

    def clear_caches(self) -> None:
        from kneefm.models import matcher

        matcher._TEMPLATE_CACHE.clear()

    def use(self, which: str) -> None:
        refine, descriptors = self.old if which == "old" else self.new
        self.matchers.refine = refine
        self.fmnet.refined_descriptors = descriptors


def matcher_for(method: str, in_dim: int):
    from kneefm.correspondence import get_matcher
    from kneefm.models.matcher import FMNetMatcher

    if method == "fmnet":
        return FMNetMatcher(make_net(in_dim), k=35)
    return get_matcher(method, k=35)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--subjects", type=int, default=9)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--accuracy", action="store_true")
    ap.add_argument("--methods", nargs="+", default=["fm_procrustes", "fm_optimization", "fmnet"])
    ap.add_argument("--structures", nargs="+", default=list(STRUCTURES))
    ap.add_argument("--phantom", type=Path, help="an existing phantom folder (default: generate one)")
    ap.add_argument("--cache", type=Path, help="pickle of shapes + descriptors (written if absent)")
    ap.add_argument("--baseline", default="HEAD", help="git revision of the previous refine.py / pointmap.py")
    args = ap.parse_args()
    import torch

    from kneefm.evaluation.correspondence_error import euclidean_errors

    torch.set_num_threads(1)
    ids, data, gt = build_data(max(args.subjects, 2), args.phantom, args.cache)
    versions = Versions(args.baseline)
    print(f"speed: {ids[0]} -> {ids[1]}, best of {args.repeat}, CPU s per pair (1 thread)")
    for method in args.methods:
        for s in args.structures:
            (t, ft), (sh, fs) = data[(ids[0], s)], data[(ids[1], s)]
            matcher = matcher_for(method, ft.shape[1])
            best = {"old": np.inf, "new": np.inf}
            res = {}
            for _ in range(args.repeat):
                for which in ("old", "new"):
                    versions.use(which)
                    versions.clear_caches()                    # FMNet: the template forward counts once per
                    matcher.match(t, sh, ft, fs)               # run, so warm it, then time the pair
                    t0 = time.process_time()
                    res[which] = matcher.match(t, sh, ft, fs)
                    best[which] = min(best[which], time.process_time() - t0)
            diff = int(np.sum(res["old"].t2s != res["new"].t2s))
            steps = ", ".join(f"{k} {v:.3f}" for k, v in res["new"].timings.items() if k != "total")
            print(f"  {method:15s} {s:3s}: old {best['old']:.3f} s, new {best['new']:.3f} s, "
                  f"x{best['old'] / best['new']:.2f}; t2s differ at {diff}/{t.n_verts}; new steps: {steps}",
                  flush=True)
    if not args.accuracy:
        return
    print(f"accuracy: {ids[0]} -> {len(ids) - 1} subjects per structure, mean Euclidean error (mm)")
    for method in args.methods:
        for s in args.structures:
            t, ft = data[(ids[0], s)]
            matcher = matcher_for(method, ft.shape[1])
            err = {"old": [], "new": []}
            diffs = 0
            for sid in ids[1:]:
                sh, fs = data[(sid, s)]
                true = gt.map_points(t.verts, ids[0], sid)
                maps = {}
                for which in ("old", "new"):
                    versions.use(which)
                    versions.clear_caches()
                    maps[which] = matcher.match(t, sh, ft, fs).t2s
                    err[which].append(float(euclidean_errors(maps[which], sh, true).mean()))
                diffs += int(np.sum(maps["old"] != maps["new"]))
            print(f"  {method:15s} {s:3s}: old {np.mean(err['old']):.3f} mm, new {np.mean(err['new']):.3f} mm; "
                  f"template vertices mapped differently: {diffs} of {t.n_verts * (len(ids) - 1)}", flush=True)
    versions.use("new")


if __name__ == "__main__":
    main()
