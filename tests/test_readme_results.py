"""The README's "Using the results" Python block runs, as written, on a run made as it says
(``train.py method=icp structure=all``, here on a tiny phantom), so the section stays true."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = ["method=icp", "structure=all", "data.n_subjects=5", "data.spacing=[1.2,1.2,1.2]", "shape.target_faces=1500",
        "shape.k=20", "n_jobs=1", "ssm.specificity.n_samples=20", "ssm.figures.enabled=false"]


def readme_block(heading: str, first_line: str) -> str:
    """The first ```python block after ``heading`` that starts with ``first_line``."""
    text = (ROOT / "README.md").read_text()
    section = text[text.index(heading):]
    for block in re.findall(r"```python\n(.*?)```", section, flags=re.S):
        if block.startswith(first_line):
            return block
    raise AssertionError(f"no python block starting with {first_line!r} under {heading!r}")


@pytest.mark.slow
def test_the_using_the_results_block_runs_on_a_run(tmp_path):
    env = dict(os.environ, OMP_NUM_THREADS="1", CI="1")
    cmd = [sys.executable, "train.py", f"paths.data_dir={tmp_path / 'data'}", f"paths.log_dir={tmp_path / 'logs'}", *TINY]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = next((tmp_path / "logs" / "runs" / "icp_all").iterdir())
    block = readme_block("## Using the results", "from pathlib import Path")
    assert 'run = Path("logs/runs/icp_all/<time>")' in block
    block = block.replace('run = Path("logs/runs/icp_all/<time>")', f"run = Path({str(run)!r})")
    block = block.replace("phantom_000_FC", f"{sorted(p.name for p in (run / 'exports' / 'shapeworks').glob('*_FC_local.particles'))[0].removesuffix('_FC_local.particles')}_FC")
    namespace: dict = {}
    exec(compile(block, "README.md (Using the results)", "exec"), namespace)
    assert namespace["fit_world"].shape == namespace["points"][namespace["k"]].shape
    assert namespace["verts"].shape[1] == 3 and namespace["local"].shape == namespace["world"].shape
