"""End-to-end ``train.py`` runs on a tiny phantom and on a folder of unseen label maps."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = ["data.n_subjects=4", "data.spacing=[1.2,1.2,1.2]", "shape.target_faces=1500", "shape.k=20", "n_jobs=1"]


def _train(tmp_path: Path, *overrides: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1", CI="1")
    cmd = [sys.executable, "train.py", f"paths.data_dir={tmp_path / 'data'}", f"paths.log_dir={tmp_path / 'logs'}",
           *overrides]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)


def _run_dir(tmp_path: Path, task: str) -> Path:
    runs = sorted((tmp_path / "logs" / "runs" / task).iterdir())
    assert runs, f"no run directory for {task}"
    return runs[-1]


@pytest.mark.slow
def test_icp_run_on_tiny_phantom_writes_the_contracted_outputs(tmp_path):
    proc = _train(tmp_path, "method=icp", "structure=FC", *TINY)
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = _run_dir(tmp_path, "icp_FC")
    reg = np.load(run / "registered.npz")
    ids = list(reg["subject_ids"])
    assert len(ids) == 4 and set(reg["split"]) <= {"train", "test"}
    template = str(reg["template_id"])
    assert template in ids and reg["split"][ids.index(template)] == "train"
    pts, faces = reg["FC_points"], reg["FC_template_faces"]
    assert pts.shape[0] == 4 and pts.shape[2] == 3 and faces.max() < pts.shape[1]
    metrics = json.loads((run / "metrics.json").read_text())
    fc = metrics["test"]["FC"]
    # ICP is far better than chance (FC spans ~60 mm) but not perfect on a non-rigid population
    assert 0.2 < fc["error_mean_mm"] < 10.0 and fc["error_p90_mm"] >= fc["error_median_mm"]
    assert 0.0 <= fc["flip_rate"] <= 1.0 and "flip_rate" in metrics["test"]
    events = list((tmp_path / "logs" / "tensorboard" / "FC").rglob("events.out.tfevents*"))
    assert events, "no TensorBoard events written"
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(events[0].parent)).Reload()
    assert "test/FC/error_mean_mm" in acc.Tags()["scalars"]
    assert "correspondence/FC" in acc.Tags()["images"]
    # a second run reuses the cached registration and reports the same errors
    proc = _train(tmp_path, "method=icp", "structure=FC", *TINY)
    assert proc.returncode == 0, proc.stderr[-3000:]
    again = json.loads((_run_dir(tmp_path, "icp_FC") / "metrics.json").read_text())
    assert again["test"]["FC"]["error_mean_mm"] == pytest.approx(fc["error_mean_mm"])
    # matching and scoring in two worker processes gives the same registration and errors
    serial_overrides = [o for o in TINY if not o.startswith("n_jobs=")]
    proc = _train(tmp_path, "method=icp", "structure=FC", *serial_overrides, "n_jobs=2", "reuse_registration=false")
    assert proc.returncode == 0, proc.stderr[-3000:]
    parallel = _run_dir(tmp_path, "icp_FC")
    assert np.array_equal(np.load(parallel / "registered.npz")["FC_points"], pts)
    par = json.loads((parallel / "metrics.json").read_text())["test"]["FC"]
    for key in ("error_mean_mm", "error_p90_mm", "error_geodesic_mean"):
        assert par[key] == pytest.approx(fc[key], rel=1e-12), key


@pytest.mark.slow
def test_a_run_cut_to_the_images_common_field_of_view(tmp_path):
    """``shape.common_fov_margin_mm``: the bones' template is cut open where the shortest image ends,
    the cartilage is left whole, and the SSM stage (Dice of the open bones included) runs on it."""
    from kneefm.geometry.mesh_ops import boundary_loops

    proc = _train(tmp_path, "method=icp", "structure=all", *TINY, "shape.common_fov_margin_mm=3")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "common field of view: the template's FB keeps" in proc.stderr + proc.stdout
    run = _run_dir(tmp_path, "icp_all")
    reg = np.load(run / "registered.npz")
    assert len(boundary_loops(reg["FB_template_faces"])) >= 1 and len(boundary_loops(reg["TB_template_faces"])) >= 1
    assert all(boundary_loops(reg[f"{s}_template_faces"]) == [] for s in ("FC", "TCM", "TCL"))
    metrics = json.loads((run / "metrics.json").read_text())["test"]
    assert 0.2 < metrics["FB"]["error_mean_mm"] < 10.0
    dice = json.loads((run / "ssm.json").read_text())["models"]["pca_pdm"]["fit"]["dice"]["per_structure"]
    assert dice["FB"] > 0.85 and dice["TB"] > 0.8
    # experiments/common_fov.py against a whole run of the same data: the whole run's own error,
    # the cut template a part of the whole one
    proc = _train(tmp_path, "method=icp", "structure=FB", *TINY, "callbacks.ssm=null")
    assert proc.returncode == 0, proc.stderr[-3000:]
    from experiments.common_fov import compare, find_runs

    runs = find_runs([tmp_path / "logs"])
    assert set(runs) == {("icp", s, True) for s in ("FB", "TB", "FC", "TCM", "TCL")} | {("icp", "FB", False)}
    (row,) = compare(runs)
    whole = json.loads((runs[("icp", "FB", False)] / "metrics.json").read_text())["test"]["FB"]["error_mean_mm"]
    assert row["structure"] == "FB" and 0.5 < row["kept"] < 1.0
    assert float(row["whole"].split(" / ")[0]) == pytest.approx(whole, abs=0.006)
    assert row["cut_mean"] == pytest.approx(metrics["FB"]["error_mean_mm"], abs=1e-3)


@pytest.mark.slow
def test_folder_of_unseen_label_maps_with_other_spacing_origin_and_orientation(tmp_path):
    """Phantom label arrays rewritten with an oblique, anisotropic, flipped grid: a dataset never seen."""
    from scipy.spatial.transform import Rotation

    from kneefm.data.io import read_label_map, write_label_map
    from kneefm.data.phantom import PhantomConfig, generate_phantom

    src = tmp_path / "src"
    generate_phantom(src, PhantomConfig(n_subjects=3, seed=5, spacing=(1.2, 1.2, 1.2)))
    dst = tmp_path / "unseen"
    affine = np.eye(4)
    affine[:3, :3] = Rotation.from_euler("zxy", [25, -15, 170], degrees=True).as_matrix() @ np.diag([0.9, 1.1, 1.4])
    affine[:3, 3] = [-80.0, 140.0, -33.0]
    for i, p in enumerate(sorted((src / "images").iterdir())):
        lm = read_label_map(p)
        write_label_map(dst / "images" / f"knee{i}.mhd" if i % 2 else dst / "images" / f"knee{i}.nii.gz",
                        lm.labels[::-1], affine)
    proc = _train(tmp_path, "data=folder", f"data.root={dst}", "method=icp", "structure=FB",
                  "shape.target_faces=1500", "shape.k=20", "n_jobs=1")
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = _run_dir(tmp_path, "icp_FB")
    reg = np.load(run / "registered.npz")
    assert sorted(reg["subject_ids"]) == ["knee0", "knee1", "knee2"]
    # registered points lie in each subject's world frame: near the rewritten grid's voxels
    centre = affine[:3, :3] @ (np.array(lm.labels.shape) / 2) + affine[:3, 3]
    assert np.linalg.norm(reg["FB_points"].reshape(-1, 3).mean(0) - centre) < 100
    metrics = json.loads((run / "metrics.json").read_text())
    assert "error_mean_mm" not in metrics["test"]["FB"]  # no ground truth for real data


def test_bad_data_root_gives_a_clear_error_without_traceback(tmp_path):
    proc = _train(tmp_path, "data=folder", f"data.root={tmp_path / 'missing'}", "method=icp", "structure=FB")
    assert proc.returncode == 2
    assert "kneefm: error:" in proc.stderr and "does not exist" in proc.stderr
    assert "Traceback" not in proc.stderr


FMNET_TINY = [*TINY, "data.n_subjects=5", "model.n_train_subjects=3", "model.n_val_pairs=1", "model.n_anchors=100",
              "model.n_samples=100", "model/extractor=gcn"]


@pytest.mark.slow
def test_fmnet_fast_dev_run_through_train_py(tmp_path):
    proc = _train(tmp_path, "method=fmnet", "structure=TCL", *FMNET_TINY, "trainer.fast_dev_run=true")
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = _run_dir(tmp_path, "fmnet_TCL")
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["method"] == "fmnet" and np.isfinite(metrics["test"]["TCL"]["error_mean_mm"])
    assert np.load(run / "registered.npz")["TCL_points"].shape[0] == 5


@pytest.mark.slow
def test_fmnet_ddp_with_two_cpu_processes(tmp_path):
    proc = _train(tmp_path, "method=fmnet", "structure=TCL", *FMNET_TINY, "trainer.max_steps=4",
                  "trainer.val_check_interval=2", "trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "distributed_backend=gloo" in proc.stderr + proc.stdout or "world_size: 2" in proc.stderr + proc.stdout
    run = _run_dir(tmp_path, "fmnet_TCL")
    assert (run / "checkpoints" / "TCL" / "last.ckpt").exists()
    assert np.load(run / "registered.npz")["TCL_points"].shape[0] == 5


@pytest.mark.slow
def test_fmnet_runs_are_reproducible_from_their_seed_and_resume_from_a_checkpoint(tmp_path):
    base = ["method=fmnet", "structure=TCL", *FMNET_TINY, "trainer.val_check_interval=3", "reuse_registration=false",
            "callbacks.ssm=null"]
    args = [*base, "trainer.max_steps=6"]
    first = _train(tmp_path, *args)
    assert first.returncode == 0, first.stderr[-3000:]
    run1 = _run_dir(tmp_path, "fmnet_TCL")
    second = _train(tmp_path, *args)
    assert second.returncode == 0, second.stderr[-3000:]
    run2 = _run_dir(tmp_path, "fmnet_TCL")
    assert run1 != run2
    np.testing.assert_array_equal(np.load(run1 / "registered.npz")["TCL_points"],
                                  np.load(run2 / "registered.npz")["TCL_points"])
    import torch

    w1 = torch.load(run1 / "checkpoints" / "TCL" / "last.ckpt", weights_only=False)["state_dict"]
    w2 = torch.load(run2 / "checkpoints" / "TCL" / "last.ckpt", weights_only=False)["state_dict"]
    assert all(torch.equal(w1[k], w2[k]) for k in w1)
    # resume: continue the first run's training from its last checkpoint up to 9 steps
    resumed = _train(tmp_path, *base, "trainer.max_steps=9",
                     f"model.ckpt_path={run1 / 'checkpoints' / 'TCL' / 'last.ckpt'}")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    run3 = _run_dir(tmp_path, "fmnet_TCL")
    ckpt = torch.load(run3 / "checkpoints" / "TCL" / "last.ckpt", weights_only=False)
    assert ckpt["global_step"] == 9


@pytest.mark.parametrize("loss,tta", [("unsupervised", 2), ("both", 0)])
def test_deep_fmap_trains_and_maps_through_train_py(tmp_path, loss, tta):
    """The unsupervised deep functional map from train.py: training, checkpoints, metrics, flip rate;
    ``both`` adds the soft error on ICP pseudo-ground-truth; ``tta`` steps adapt per pair."""
    proc = _train(tmp_path, "method=deep_fmap", "structure=TCL", *TINY, "data.n_subjects=5",
                  "model.n_train_subjects=3", "model.n_val_pairs=1", "model.net.width=16", "model.net.out_dim=16",
                  "model.n_samples=100", "model.n_anchors=100", f"model.loss={loss}", f"model.tta_steps={tta}",
                  "model.feature_dims=8",      # fewer than out_dim: the checkpoint must carry it to reproduce
                  "trainer.max_steps=6", "trainer.val_check_interval=3", "callbacks.ssm=null")
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = _run_dir(tmp_path, "deep_fmap_TCL")
    tcl = json.loads((run / "metrics.json").read_text())["test"]["TCL"]
    assert 0.0 < tcl["error_mean_mm"] < 15.0 and 0.0 <= tcl["flip_rate"] <= 1.0
    assert (run / "checkpoints" / "TCL" / "last.ckpt").exists()
    registered = np.load(run / "registered.npz")
    assert registered["TCL_points"].shape[0] == 5
    if tta == 0:   # the matcher reloads from its checkpoint alone and maps a subject exactly as in the run
        _assert_deep_fmap_checkpoint_reproduces_the_run(run, registered)


def _assert_deep_fmap_checkpoint_reproduces_the_run(run: Path, registered) -> None:
    from omegaconf import OmegaConf

    from kneefm.geometry.pipeline import prepare_shape
    from kneefm.runs.datasets import build_dataset
    from kneefm.runs.deep_fmap import load_deep_fmap_matcher
    from kneefm.runs.train import shape_params_from

    cfg = OmegaConf.load(run / ".hydra" / "config.yaml")
    dataset, params = build_dataset(cfg.data), shape_params_from(cfg)
    ids = [str(i) for i in registered["subject_ids"]]
    template_id = str(registered["template_id"])
    subject_id = next(i for i, s in zip(ids, registered["split"]) if s == "test" and i != template_id)
    template, subject = (prepare_shape(dataset, i, "TCL", params, cfg.paths.cache_dir) for i in (template_id, subject_id))
    checkpoint = run / "checkpoints" / "TCL" / "best.ckpt"
    matcher = load_deep_fmap_matcher(checkpoint if checkpoint.exists() else run / "checkpoints" / "TCL" / "last.ckpt")
    points = matcher.match(template, subject).registered_points(subject)
    np.testing.assert_allclose(points, registered["TCL_points"][ids.index(subject_id)], atol=1e-3)


@pytest.mark.parametrize("override,message", [("ssm.variance=2", "ssm.variance=2 is out of range"),
                                              ("ssm.variance=high", "bad setting ssm.variance"),
                                              ("method=nope", "nope")])
def test_bad_settings_fail_before_any_work_in_one_line(tmp_path, override, message):
    proc = _train(tmp_path, override, *TINY)
    assert proc.returncode != 0
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "data").exists()             # no phantom generated, nothing meshed
