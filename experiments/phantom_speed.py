"""Phantom generation: old (a git revision) vs working-tree code, bit-identity and speed.

Usage (from the repository root)::

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=. .venv/bin/python experiments/phantom_speed.py \
        [--ref HEAD] [--subjects 4] [--repeats 3] [--config default|realistic]

1. Extracts ``kneefm/data/phantom`` at ``--ref`` (``git archive``) into a temporary folder as the
   package ``phantom_ref`` (its absolute imports of ``kneefm.*`` outside the phantom use the
   working tree's modules, which the phantom speed-up does not touch).
2. Bit-identity: writes ``--subjects`` subjects with both codes (``generate_phantom``) into two
   folders and compares every file: NIfTI header bytes and decoded voxel arrays (the gzip
   stream carries an mtime, so the compressed bytes are not compared), every array of every
   ground-truth ``.npz`` (dtype, shape, bytes), ``split.json`` / ``phantom.json`` byte for byte.
3. Speed: ``generate_subject`` of the same subjects with old and new code interleaved
   (old, new, old, new, ...), CPU seconds per subject by ``time.process_time``; prints the best
   and the median over ``--repeats`` per code and their ratio. Run with one BLAS thread, as the
   generator's parallel workers are.
"""

from __future__ import annotations

import argparse
import importlib
import io
import json
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

CONFIGS = {"default": {}, "realistic": {"plate_variation": "realistic", "autoseg_errors": "realistic"}}


def load_reference(ref: str, into: Path):
    """Import ``kneefm/data/phantom`` of git revision ``ref`` as the package ``phantom_ref``."""
    blob = subprocess.run(["git", "archive", ref, "kneefm/data/phantom"], check=True, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
        tar.extractall(into, filter="data")
    (into / "kneefm" / "data" / "phantom").rename(into / "phantom_ref")
    sys.path.insert(0, str(into))
    return importlib.import_module("phantom_ref")


def compare_folders(a: Path, b: Path) -> list[str]:
    """Differences between two phantom folders (empty list: identical content)."""
    import nibabel as nib

    problems = []
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    if files_a != files_b:
        return [f"file lists differ: {set(files_a) ^ set(files_b)}"]
    for rel in files_a:
        fa, fb = a / rel, b / rel
        if rel.name.endswith(".nii.gz"):
            ia, ib = nib.load(str(fa)), nib.load(str(fb))
            if ia.header.binaryblock != ib.header.binaryblock:
                problems.append(f"{rel}: NIfTI headers differ")
            da, db = np.asarray(ia.dataobj), np.asarray(ib.dataobj)
            if da.dtype != db.dtype or da.shape != db.shape or da.tobytes() != db.tobytes():
                problems.append(f"{rel}: voxel arrays differ ({int((da != db).sum())} voxels)")
        elif rel.suffix == ".npz":
            with np.load(fa) as za, np.load(fb) as zb:
                if sorted(za.files) != sorted(zb.files):
                    problems.append(f"{rel}: array names differ")
                for k in za.files:
                    x, y = za[k], zb[k]
                    if x.dtype != y.dtype or x.shape != y.shape or x.tobytes() != y.tobytes():
                        problems.append(f"{rel}:{k} differs")
        elif fa.read_bytes() != fb.read_bytes():
            problems.append(f"{rel}: bytes differ")
    return problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", default="HEAD")
    ap.add_argument("--subjects", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--config", choices=sorted(CONFIGS), default="default")
    args = ap.parse_args(argv)

    from kneefm.data import phantom as new

    with tempfile.TemporaryDirectory(prefix="phantom_speed_") as tmp:
        tmp = Path(tmp)
        old = load_reference(args.ref, tmp / "src")
        overrides = dict(n_subjects=args.subjects, **CONFIGS[args.config])
        old.generate_phantom(tmp / "old", old.PhantomConfig(**overrides))
        new.generate_phantom(tmp / "new", new.PhantomConfig(**overrides))
        problems = compare_folders(tmp / "old", tmp / "new")
        n_files = sum(1 for p in (tmp / "new").rglob("*") if p.is_file())
        print(f"bit-identity ({args.config}, {args.subjects} subjects, {n_files} files): "
              + ("IDENTICAL" if not problems else "DIFFERENT\n  " + "\n  ".join(problems)))

        cfg = {"old": old.PhantomConfig(**overrides), "new": new.PhantomConfig(**overrides)}
        gen = {"old": old.generate_subject, "new": new.generate_subject}
        times = {"old": [], "new": []}
        for _ in range(args.repeats):
            for code in ("old", "new"):
                t0 = time.process_time()
                for i in range(args.subjects):
                    gen[code](i, cfg[code])
                times[code].append((time.process_time() - t0) / args.subjects)
        for code in ("old", "new"):
            print(f"{code}: CPU s/subject best {min(times[code]):.3f}  median {np.median(times[code]):.3f}  "
                  f"all {json.dumps([round(t, 3) for t in times[code]])}")
        print(f"speed-up (best / best): {min(times['old']) / min(times['new']):.2f}x   "
              f"(median / median): {np.median(times['old']) / np.median(times['new']):.2f}x")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
