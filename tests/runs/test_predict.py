"""``predict.py``: a trained run's SSM applied to new segmentations, as a user runs it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kneefm.data.io import read_label_map, write_label_map

ROOT = Path(__file__).resolve().parents[2]
# tests/runs/test_eval.py's tiny settings, with every structure (the completion needs several)
TINY = ["method=icp", "structure=all", "data.n_subjects=6", "data.spacing=[1.2,1.2,1.2]", "shape.target_faces=1500",
        "shape.k=20", "n_jobs=1", "ssm.specificity.n_samples=50", "ssm.save_models=true", "ssm.figures.enabled=false"]
ENV = dict(os.environ, OMP_NUM_THREADS="1", CI="1")


def _run(script: str, *args: str):
    return subprocess.run([sys.executable, script, *args], cwd=ROOT, env=ENV, capture_output=True, text=True,
                          timeout=600)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("predict")
    paths = [f"paths.data_dir={tmp / 'data'}", f"paths.log_dir={tmp / 'logs'}"]
    train = _run("train.py", *TINY, *paths)
    assert train.returncode == 0, train.stderr[-3000:]
    run_dir = next((tmp / "logs" / "runs").rglob("registered.npz")).parent
    data_root = next((tmp / "data").glob("phantom_n6_seed0"))
    return tmp, run_dir, data_root


def _subject_dirs(log_dir: Path) -> list[Path]:
    return sorted(p for p in (log_dir / "predict").glob("*/*") if p.is_dir() and not p.name.startswith("."))


def test_regularise_and_complete_a_new_subject(trained):
    tmp, run_dir, data = trained
    autoseg = sorted((data / "autoseg").glob("*.nii.gz"))[0]
    logs = tmp / "logs_reg"
    reg = _run("predict.py", f"run={run_dir}", f"input={autoseg}", "task=regularise", f"paths.log_dir={logs}")
    assert reg.returncode == 0, reg.stderr[-3000:]
    (out,) = _subject_dirs(logs)
    assert out.name == autoseg.name.removesuffix(".nii.gz") and str(out.parent) in reg.stdout
    for name in ("regularised.nii.gz", "model_fit.nii.gz", "report.json", *(f"fit_{s}.ply" for s in
                                                                          ("FB", "TB", "FC", "TCM", "TCL"))):
        assert (out / name).exists(), name
    report = json.loads((out / "report.json").read_text())
    assert report["scores"]["FB"]["regularised"]["dice"] > 0.5
    assert {"dice", "hausdorff"} <= set(report["scores"]["FC"]["model_fit"])
    assert report["iterations"] >= 1 and isinstance(report["warnings"], list)
    source = read_label_map(autoseg)
    regd = read_label_map(out / "regularised.nii.gz")
    assert regd.labels.shape == source.labels.shape and np.allclose(regd.affine, source.affine)

    # completion: a label map without its medial tibial cartilage (label 4)
    lm = read_label_map(sorted((data / "images").glob("*.nii.gz"))[1])
    labels = lm.labels.copy()
    labels[labels == 4] = 0
    cut = write_label_map(tmp / "in" / "noTCM.nii.gz", labels, lm.affine)
    logs = tmp / "logs_complete"
    done = _run("predict.py", f"run={run_dir}", f"input={cut.parent}", "task=complete", f"paths.log_dir={logs}")
    assert done.returncode == 0, done.stderr[-3000:]
    (out,) = _subject_dirs(logs)
    assert sorted(p.name for p in out.iterdir()) == ["completed.nii.gz", "predicted_TCM.ply",
                                                    "predicted_TCM_std.npy", "report.json"]
    from kneefm.export.ply import read_ply, read_ply_colours
    verts, _ = read_ply(out / "predicted_TCM.ply")
    std = np.load(out / "predicted_TCM_std.npy")
    assert std.shape == (len(verts),) and (std > 0).all()
    colours = read_ply_colours(out / "predicted_TCM.ply")       # the sd on cividis: largest sd brightest
    assert colours is not None and colours[np.argmax(std)].sum() > colours[np.argmin(std)].sum()
    report = json.loads((out / "report.json").read_text())
    assert list(report["predicted"]) == ["TCM"] and report["observed"] == ["FB", "TB", "FC", "TCL"]
    assert report["fit_rms_observed_mm"] < 10 and report["predicted"]["TCM"]["max_sd_mm"] == pytest.approx(std.max())
    completed = read_label_map(out / "completed.nii.gz").labels
    assert (completed == 4).sum() > 0 and np.array_equal(completed[labels != 0], labels[labels != 0])


def test_a_knee_of_the_other_side_with_one_tibial_label_is_mirrored_split_and_written_back(trained):
    """The phantom's knees are left knees (RAS: lateral plate at the larger x). A right knee (a
    phantom label map reflected in world x) whose plates share one label is mirrored onto the
    model's left knees, split, fitted exactly as the left knee it mirrors, and every output is in
    the right knee's frame and label convention."""
    from kneefm.data.sides import mirror_affine
    from kneefm.export.ply import read_ply

    tmp, run_dir, data = trained
    lm = read_label_map(sorted((data / "images").glob("*.nii.gz"))[2])
    labels = np.where(np.isin(lm.labels, (4, 5)), 9, lm.labels)              # TCM, TCL -> one label 9
    write_label_map(tmp / "sides" / "left.nii.gz", labels, lm.affine)
    right = write_label_map(tmp / "sides" / "right.nii.gz", labels, mirror_affine(lm.affine))
    (tmp / "sides.csv").write_text("id,side\nleft,left\nright,right\n")
    logs = tmp / "logs_sides"
    proc = _run("predict.py", f"run={run_dir}", f"input={right.parent}", "task=regularise", f"paths.log_dir={logs}",
                f"predict.knee_sides={tmp / 'sides.csv'}", "predict.split_tibial_cartilage=9")
    assert proc.returncode == 0, proc.stderr[-3000:]
    outs = {p.name: p for p in _subject_dirs(logs)}
    reports = {k: json.loads((p / "report.json").read_text()) for k, p in outs.items()}
    assert reports["right"]["mirrored"] and not reports["left"]["mirrored"]
    for name in ("FB", "TCM", "TCL"):      # the mirrored, split right knee fits as the left knee does
        dl, dr = (reports[k]["scores"][name]["model_fit"]["dice"] for k in ("left", "right"))
        assert abs(dl - dr) < 0.02, (name, dl, dr)
        assert reports["right"]["scores"][name]["regularised"]["dice"] > 0.5, name
    assert reports["right"]["fit_mean_distance_mm"] < 3.0       # the plates were split the right way round
    fit_right, _ = read_ply(outs["right"] / "fit_FB.ply")      # in the right knee's world frame: x reflected
    fit_left, _ = read_ply(outs["left"] / "fit_FB.ply")
    np.testing.assert_allclose(fit_right.mean(0), fit_left.mean(0) * [-1, 1, 1], atol=1.0)
    written = read_label_map(outs["right"] / "regularised.nii.gz")
    assert np.allclose(written.affine, mirror_affine(lm.affine))
    assert set(np.unique(written.labels)) <= {0, 1, 2, 3, 9} and (written.labels == 9).sum() > 0


def test_a_label_map_of_another_convention_is_one_clear_line(trained):
    tmp, run_dir, data = trained
    lm = read_label_map(sorted((data / "images").glob("*.nii.gz"))[0])
    bad = write_label_map(tmp / "bad" / "other_labels.nii.gz", np.where(lm.labels > 0, 7 + (lm.labels > 3), 0),
                          lm.affine)
    proc = _run("predict.py", f"run={run_dir}", f"input={bad}", "task=regularise", f"paths.log_dir={tmp / 'lb'}")
    assert proc.returncode == 2
    errors = [line for line in proc.stderr.splitlines() if line.startswith("kneefm: error:")]
    assert len(errors) == 1 and str(bad) in errors[0] and "[7, 8]" in errors[0]
    assert "another label convention" in errors[0] and "Traceback" not in proc.stderr
    assert _subject_dirs(tmp / "lb") == []


def test_a_run_without_saved_models_is_refused(trained, tmp_path):
    _, run_dir, _ = trained
    (tmp_path / "run.yaml").write_text((run_dir / "run.yaml").read_text())
    proc = _run("predict.py", f"run={tmp_path}", f"input={tmp_path}", f"paths.log_dir={tmp_path / 'logs'}")
    assert proc.returncode == 2 and "ssm.save_models=true" in proc.stderr and "Traceback" not in proc.stderr
