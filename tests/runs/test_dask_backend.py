"""``parallel.backend=dask``: a ``train.py`` run whose per-subject work (shapes, matching, scoring)
runs on a Dask LocalCluster of two workers gives the registration of the loky backend, bit for bit."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
TINY = ["method=icp", "structure=FC", "data.n_subjects=4", "data.spacing=[1.2,1.2,1.2]", "shape.target_faces=1500",
        "shape.k=20", "n_jobs=2", "callbacks.ssm=null"]


def _train(tmp_path: Path, backend: str) -> tuple[subprocess.CompletedProcess, Path]:
    """One run with its own (cold) cache and log folders; the phantom is shared."""
    env = dict(os.environ, OMP_NUM_THREADS="1", CI="1")
    cmd = [sys.executable, "train.py", f"paths.data_dir={tmp_path / 'data'}", f"paths.cache_dir={tmp_path / backend}",
           f"paths.log_dir={tmp_path / 'logs' / backend}", f"parallel.backend={backend}", *TINY]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = sorted((tmp_path / "logs" / backend / "runs" / "icp_FC").iterdir())
    return proc, runs[-1]


@pytest.mark.slow
def test_dask_local_cluster_gives_the_loky_registration_bit_for_bit(tmp_path):
    pytest.importorskip("dask.distributed")
    loky, loky_run = _train(tmp_path, "loky")
    dask, dask_run = _train(tmp_path, "dask")
    assert "Dask: LocalCluster of 2 worker processes" in dask.stdout + dask.stderr
    assert "Dask:" not in loky.stdout + loky.stderr
    assert not [line for line in (dask.stdout + dask.stderr).splitlines()  # no INFO line per worker and comm
                if "[distributed." in line and "[INFO]" in line]
    # the workers wrote the shapes into the (cold) cache of the dask run
    assert len(list((tmp_path / "dask" / "shapes").glob("shape_FC_*.npz"))) == 4
    ref, got = np.load(loky_run / "registered.npz"), np.load(dask_run / "registered.npz")
    assert sorted(ref.files) == sorted(got.files)
    for key in ref.files:
        assert ref[key].dtype == got[key].dtype and np.array_equal(ref[key], got[key]), key
    m_ref, m_got = (json.loads((run / "metrics.json").read_text())["test"]["FC"] for run in (loky_run, dask_run))
    for key in ("error_mean_mm", "error_p90_mm", "error_geodesic_mean"):
        assert m_got[key] == m_ref[key], key


def test_bad_backend_is_one_error_line(tmp_path):
    env = dict(os.environ, CI="1")
    cmd = [sys.executable, "train.py", f"paths.data_dir={tmp_path / 'data'}", f"paths.log_dir={tmp_path / 'logs'}",
           "parallel.backend=ray"]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert "kneefm: error: parallel.backend=ray is not one of the choices: expected one of loky | dask" in proc.stderr
    assert not (tmp_path / "data").exists()                  # refused before any work
