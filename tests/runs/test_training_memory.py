"""A ``structure=all`` run of a learned method frees each structure's training data (geodesics,
descriptors, pseudo-ground-truth) once that structure is trained, not at the end of the run.

Lightning's trainer and its connectors form reference cycles, so only a garbage collection frees
a used trainer with its data; the run must not depend on when Python decides to run one. The
run here has the collector switched off: the only collections are the run's own."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TINY = ["structure=all", "data.n_subjects=5", "data.spacing=[1.2,1.2,1.2]", "shape.target_faces=1500", "shape.k=20",
        "n_jobs=1", "model.n_train_subjects=3", "model.n_val_pairs=1", "trainer.max_steps=2", "callbacks.ssm=null"]

# Runs train.py in this interpreter with automatic garbage collection off, keeps a weak reference
# to every training data set the run builds, and prints which are still alive when the next one
# is built and at the end.
SPY = r"""
import gc, json, runpy, sys, weakref
sys.path.insert(0, {root!r})
gc.disable()
alive_when_next_built, refs = [], []

def watch(build, structure_of, data_of):
    def spy(*args):
        out = build(*args)
        alive_when_next_built.extend(s for s, r in refs if r() is not None)
        refs.append((structure_of(args), weakref.ref(data_of(out))))
        return out
    return spy

import kneefm.runs.fmnet as fmnet, kneefm.runs.deep_fmap as deep
# fmnet: build_pair_data(cfg, shape_data, structure) -> (PairDataModule, in_dim)
fmnet.build_pair_data = watch(fmnet.build_pair_data, lambda a: a[2], lambda out: out[0])
# deep_fmap: prepare_deep_shapes(..., label="deep_fmap inputs <S>") -> [DeepShape, ...]
deep.prepare_deep_shapes = watch(deep.prepare_deep_shapes, lambda a: a[-1].split()[-1], lambda out: out[0])
sys.argv = ["train.py", *{overrides!r}]
try:
    runpy.run_path({train!r}, run_name="__main__")
except SystemExit as exc:
    assert not exc.code, exc.code
print("SPY" + json.dumps({{"built": [s for s, _ in refs], "alive_when_next_built": alive_when_next_built}}))
"""


def _spy_run(tmp_path: Path, method: str, *extra: str) -> dict:
    overrides = [f"method={method}", *TINY, *extra, f"paths.data_dir={tmp_path / 'data'}",
                 f"paths.cache_dir={tmp_path / 'cache'}", f"paths.log_dir={tmp_path / 'logs'}"]
    code = SPY.format(root=str(ROOT), overrides=overrides, train=str(ROOT / "train.py"))
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=dict(os.environ, CI="1", OMP_NUM_THREADS="1"),
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = next(s for s in proc.stdout.splitlines() if s.startswith("SPY"))
    return json.loads(line[3:])


@pytest.mark.slow
def test_fmnet_frees_each_structures_training_data_before_the_next(tmp_path):
    seen = _spy_run(tmp_path, "fmnet", "model.n_anchors=100")
    assert seen["built"] == ["FB", "TB", "FC", "TCM", "TCL"]
    assert seen["alive_when_next_built"] == []


@pytest.mark.slow
def test_deep_fmap_frees_each_structures_training_data_before_the_next(tmp_path):
    seen = _spy_run(tmp_path, "deep_fmap", "model.net.width=16", "model.net.out_dim=16", "model.n_samples=100",
                    "model.n_anchors=100")
    assert seen["built"] == ["FB", "TB", "FC", "TCM", "TCL"]
    assert seen["alive_when_next_built"] == []
