"""experiments/run_stages.py (a run's stages from its own log lines, its memory) and
experiments/scale.py (cost per stage against n, fitted slopes, targets, outputs)."""

from __future__ import annotations

import json
import logging
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from experiments import scale
from experiments.run_stages import MemorySampler, RunRecord, Stage, parse_duration, parse_stages, stage_key
from kneefm.progress import duration, progress, stage

ROOT = Path(__file__).resolve().parents[1]
HYDRA_FORMAT = "[%(asctime)s][%(name)s][%(levelname)s] - %(message)s"       # conf/hydra: Hydra's default


@pytest.mark.parametrize("seconds", [0.004, 0.42, 9.99, 12.3, 59.4, 61, 245, 3599, 3720, 7322])
def test_parse_duration_inverts_progress_duration(seconds):
    text = duration(seconds)
    # duration() rounds: to 0.01 s below 10 s, 0.1 s below 60 s, 1 s below 1 h, 1 min above
    tol = 0.005 if seconds < 10 else 0.05 if seconds < 60 else 0.5 if seconds < 3600 else 30
    assert abs(parse_duration(text) - seconds) <= tol + 1e-9, text


def test_parse_duration_refuses_other_text():
    with pytest.raises(ValueError):
        parse_duration("soon")


def test_stages_parsed_from_the_lines_kneefm_progress_logs(tmp_path):
    """The real logger, in Hydra's format: names, items, nesting, status and times."""
    path = tmp_path / "run.log"
    handler = logging.FileHandler(path)
    handler.setFormatter(logging.Formatter(HYDRA_FORMAT))
    logger = logging.getLogger("kneefm.progress")
    old_level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        t0 = time.time()
        for _ in progress(range(3), "shapes FB,TB"):
            time.sleep(0.05)
        with stage("mapping (icp): template a -> 3 subjects, FC", heartbeat_s=None):
            for _ in progress(range(2), "icp: template -> subjects"):
                time.sleep(0.05)
        with pytest.raises(RuntimeError), stage("SSM stage (FC, 4 subjects)", heartbeat_s=None):
            raise RuntimeError("boom")
        logging.getLogger("kneefm.other").info("x: started")          # another logger: not a stage
        t1 = time.time()
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old_level)
        handler.close()
    stages = parse_stages(path.read_text().splitlines())
    assert [s.key for s in stages] == ["shapes", "mapping", "matching", "SSM stage"]
    shapes, mapping, matching, ssm = stages
    assert shapes.items == 3 and shapes.status == "done" and shapes.parent is None
    assert matching.parent == mapping.name and matching.items == 2
    assert ssm.status == "failed"
    assert mapping.start <= matching.start <= matching.end <= mapping.end
    for s in stages:
        assert t0 - 0.01 <= s.start <= s.end <= t1 + 0.01
        assert abs(s.wall_s - s.seconds) <= 0.01             # the time stamps agree with the logged duration
    assert shapes.wall_s >= 0.14


def test_stage_keys_of_a_run():
    assert stage_key("phantom phantom_n60_seed0: subjects") == "phantom"
    assert stage_key("anchor geodesics TCL") == "anchor geodesics"
    assert stage_key("ICP pseudo-ground-truth pairs") == "pseudo-GT pairs"
    assert stage_key("training FMNet: steps") == "training"
    assert stage_key("fmnet: template -> subjects") == "matching"
    assert stage_key("something new") == "something new"


def _record(n: int, stages: dict[str, float]) -> RunRecord:
    """A synthetic run of n subjects: each stage once (per structure: five times), back to back."""
    at, out = 1000.0, []
    for key, seconds in stages.items():
        repeats = 5 if key == "ICP pseudo-ground-truth pairs" else 1
        for _ in range(repeats):
            out.append(Stage(key, at, at + seconds / repeats, seconds / repeats, status="done"))
            at += seconds / repeats
    return RunRecord(command=[], returncode=0, wall_s=at - 1000.0 + 3.0, peak_rss_mb=100.0 * n, peak_pss_mb=None,
                     stages=out, log_path="")


def test_stage_table_slopes_and_targets():
    """cost = a n^p per stage: the fitted slopes are p; the pseudo-GT pairs are capped (p = 0)."""
    ns = [60, 120, 250, 507]
    runs = []
    for n in ns:
        rec = _record(n, {"phantom x: subjects": 0.5 * n, "shapes FB": 0.2 * n, "training FMNet: steps": 300.0,
                          "ICP pseudo-ground-truth pairs": 50.0, "mapping (fmnet): t": 1e-3 * n ** 2})
        runs.append({"n": n, "returncode": 0, "peak_rss_mb": rec.peak_rss_mb, "peak_pss_mb": None,
                     "stages": scale.stage_table(rec)})
    table = runs[0]["stages"]
    assert table["pseudo-GT pairs"]["count"] == 5 and table["pseudo-GT pairs"]["seconds"] == pytest.approx(50.0)
    assert table["other"]["seconds"] == pytest.approx(3.0)                     # wall time outside any stage
    assert table["pipeline"]["seconds"] == pytest.approx(runs[0]["stages"]["other"]["seconds"] + 0.2 * 60 + 300
                                                         + 50 + 1e-3 * 60 ** 2)   # less the phantom
    slopes = scale.fit_slopes(runs)
    assert slopes["shapes"] == pytest.approx(1.0) and slopes["phantom"] == pytest.approx(1.0)
    assert slopes["training"] == pytest.approx(0.0, abs=1e-9) and slopes["pseudo-GT pairs"] == pytest.approx(0.0, abs=1e-9)
    assert slopes["mapping"] == pytest.approx(2.0)
    targets = scale.check_targets(runs, slopes)
    assert targets["slope mapping"]["met"] is False                            # quadratic: flagged
    assert targets["slope shapes"]["met"] is True and targets["slope pseudo-GT pairs"]["met"] is True
    assert targets["n507_peak_mb"]["value"] == pytest.approx(50700.0) and targets["n507_peak_mb"]["met"] is False
    assert targets["n507_pipeline_s"]["met"] is (runs[-1]["stages"]["pipeline"]["seconds"] <= 45 * 60)
    assert scale.slope([10], [1.0]) is None


def test_memory_sampler_sees_a_child_process_allocating():
    code = "import time, numpy as np; a = np.ones(300 * 2**20 // 8); time.sleep(1.5)"
    proc = subprocess.Popen([sys.executable, "-c", code])
    with MemorySampler(os.getpid(), every_s=0.1) as memory:
        proc.wait()
    assert memory.peak_rss_mb >= 300                     # this process and the child, counted together
    assert len(memory.samples) >= 5
    start, end = memory.samples[0][0], memory.samples[-1][0]
    assert memory.peaks_between(start, end)[0] == memory.peak_rss_mb
    assert memory.peaks_between(end + 10, end + 20) == (None, None)
    a, b = memory.samples[1][0], memory.samples[2][0]       # a stage between two samples: the larger of them
    assert memory.peaks_between(a + 1e-4, b - 1e-4)[0] == max(memory.samples[1][1], memory.samples[2][1])


TINY_RUN = ["data.spacing=[1.2,1.2,1.2]", "shape.target_faces=1500", "shape.k=20", "callbacks.ssm=null"]


@pytest.mark.slow
def test_scale_script_on_two_tiny_phantoms(tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "experiments/scale.py", "--n", "3", "4", "--method", "icp", "--structure", "TCL",
           "--n-jobs", "1", "--out", str(out), "--overrides", *TINY_RUN]
    proc = subprocess.run(cmd, cwd=ROOT, env=dict(os.environ, OMP_NUM_THREADS="1"), capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads((out / "scale.json").read_text())
    assert [r["n"] for r in report["runs"]] == [3, 4] and all(r["returncode"] == 0 for r in report["runs"])
    for r in report["runs"]:
        st = r["stages"]
        assert {"phantom", "label-map checks", "shapes", "mapping", "pipeline", "other"} <= set(st)
        assert st["shapes"]["items"] == r["n"] and st["shapes"]["peak_rss_mb"] > 50
        assert 0 < st["pipeline"]["seconds"] < r["wall_s"]
        assert r["peak_rss_mb"] > 100 and math.isfinite(r["peak_rss_mb"])
    assert report["slopes"]["shapes"] is not None
    rows = (out / "scale.csv").read_text().splitlines()
    assert rows[0].startswith("n,stage,seconds") and len(rows) > 10
    assert (out / "scale.png").stat().st_size > 10_000


def test_benchmark_reference_icp_recovers_a_known_rigid_motion():
    """experiments/benchmark.py's plain Open3D ICP: a permuted, rotated (6 deg) and moved (25 mm)
    copy of a non-symmetric surface is matched vertex for vertex (the permutation is recovered)."""
    from types import SimpleNamespace

    import numpy as np

    from experiments.benchmark import plain_open3d_icp
    from tests.helpers.meshes import bumpy_surface, rotation

    verts, _ = bumpy_surface(resolution=30)
    perm = np.random.default_rng(3).permutation(len(verts))
    R = rotation([1.0, 2.0, 0.5], 6.0)
    moved = (verts @ R.T + np.array([25.0, -10.0, 5.0]))[perm]
    t2s = plain_open3d_icp(SimpleNamespace(verts=verts), SimpleNamespace(verts=moved))
    assert t2s.dtype == np.int64 and t2s.shape == (len(verts),)
    assert np.mean(perm[t2s] == np.arange(len(verts))) > 0.99


def test_merge_keeps_earlier_sizes_and_refuses_other_settings(tmp_path):
    from types import SimpleNamespace

    args = SimpleNamespace(method="fmnet", structure="all", n_jobs=2, overrides=["trainer.max_steps=10"])
    path = tmp_path / "scale.json"
    assert scale.earlier_runs(path, args) == []                               # nothing yet
    path.write_text(json.dumps({"method": "fmnet", "structure": "all", "n_jobs": 2,
                                "overrides": ["trainer.max_steps=10"], "runs": [{"n": 30}, {"n": 60}]}))
    assert [r["n"] for r in scale.earlier_runs(path, args)] == [30, 60]
    with pytest.raises(SystemExit, match="was measured with"):
        scale.earlier_runs(path, SimpleNamespace(**{**vars(args), "n_jobs": 1}))
