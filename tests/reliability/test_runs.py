"""Reliability of a run: cache entries with the wrong content, colliding run directories, and
mistakes (settings, checkpoint, folders) found before any work, each as one clear error."""

from __future__ import annotations

import inspect
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from kneefm.errors import KneeFMError
from kneefm.runs import preflight as pf
from kneefm.runs.config_schema import RUN_OPTIONS, SSM_OPTIONS, validate_config, values_at
from kneefm.runs.outputs import write_metrics
from kneefm.runs.registration_cache import load_registration
from kneefm.ssm.registered import RegisteredSet

ROOT = Path(__file__).resolve().parents[2]
CONF = str(ROOT / "conf")
ENV = dict(os.environ, OMP_NUM_THREADS="1", CI="1")
METHODS = sorted(p.stem for p in (ROOT / "conf" / "method").glob("*.yaml"))

pf.register_resolvers()     # as train.py / eval.py do before Hydra composes


def _compose(overrides=(), config_name="train", hydra=False):
    """The real config with ``overrides`` (``hydra``: with the hydra node, for the run directory)."""
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        extra = [] if hydra else ["paths.output_dir=/tmp/kneefm-reliability-test"]
        return compose(config_name=config_name, overrides=[*extra, *overrides], return_hydra_config=hydra)


def _run_config(tmp_path: Path, *overrides: str):
    """A train config whose every folder is under ``tmp_path``."""
    return _compose([f"paths.data_dir={tmp_path / 'data'}", f"paths.log_dir={tmp_path / 'logs'}",
                     f"paths.output_dir={tmp_path / 'run'}", *overrides])


@pytest.fixture
def no_dataset(monkeypatch):
    """``run`` must fail before the dataset is built: building it fails the test."""
    import kneefm.runs.train as train

    def forbidden(*args, **kwargs):
        pytest.fail("the dataset was built before the mistake was reported")

    monkeypatch.setattr(train, "build_dataset", forbidden)
    return train.run


# ---------------------------------------------------------------------------------- 1. registration cache
SUBJECTS = {"a": "train", "b": "train", "c": "test"}


def _entry_arrays() -> dict:
    """The arrays of a valid registration of SUBJECTS (structure FB, template a)."""
    reg = RegisteredSet.from_stored_precision(list(SUBJECTS), list(SUBJECTS.values()), "a",
                                              {"FB": np.random.default_rng(0).normal(size=(3, 4, 3))},
                                              {"FB": np.array([[0, 1, 2], [1, 2, 3]])})
    return {"subject_ids": reg.subject_ids, "split": reg.split, "template_id": np.array("a"),
            "FB_points": reg.points["FB"].astype(np.float32), "FB_template_faces": reg.faces["FB"]}


def _write(npz: Path, arrays: dict) -> None:
    np.savez(npz, **arrays)


def _truncated(npz: Path) -> None:
    _write(npz, _entry_arrays())
    data = npz.read_bytes()
    npz.write_bytes(data[: len(data) // 2])


BAD_ENTRIES = {
    "valid npz, wrong keys": (lambda f: _write(f, {"something": np.zeros(3)}), "missing array 'subject_ids'"),
    "right keys, points of the wrong shape": (lambda f: _write(f, {**_entry_arrays(), "FB_points": np.zeros((3, 4))}),
                                              "points must have shape"),
    "right keys, faces of the wrong shape": (
        lambda f: _write(f, {**_entry_arrays(), "FB_template_faces": np.zeros((2, 4), int)}), "template faces must be"),
    "right keys, split of the wrong length": (lambda f: _write(f, {**_entry_arrays(), "split": np.array(["train"])}),
                                              "split has shape"),
    "right keys, text points": (lambda f: _write(f, {**_entry_arrays(), "FB_points": np.full((3, 4, 3), "x")}),
                                "could not convert"),
    "right keys, template_id of the wrong shape": (
        lambda f: _write(f, {**_entry_arrays(), "template_id": np.array(["a", "b"])}), "is not the run's 'a'"),
    "another run's subjects": (lambda f: _write(f, {**_entry_arrays(), "subject_ids": np.array(["a", "b", "z"])}),
                               "subjects are not the run's"),
    "another run's split": (lambda f: _write(f, {**_entry_arrays(), "split": np.array(["train", "test", "test"])}),
                            "split is not the run's"),
    "another run's template": (lambda f: _write(f, {**_entry_arrays(), "template_id": np.array("b")}),
                               "template 'b' is not the run's 'a'"),
    "truncated file": (_truncated, "cannot read registered shapes"),
    "empty file": (lambda f: f.write_bytes(b""), "cannot read registered shapes"),
}


@pytest.mark.parametrize("name", list(BAD_ENTRIES))
def test_a_bad_cache_entry_is_warned_about_deleted_and_recomputed(tmp_path, caplog, name):
    write, fragment = BAD_ENTRIES[name]
    npz = tmp_path / "registrations" / "key.npz"
    npz.parent.mkdir()
    write(npz)
    write_metrics(npz.with_suffix(".json"), {"method": "icp", "test": {}})
    assert load_registration(npz, ("FB",), SUBJECTS, "a") is None              # a miss: recomputed
    assert not npz.exists() and not npz.with_suffix(".json").exists()           # never read again
    warning = next(r.getMessage() for r in caplog.records if r.levelname == "WARNING")
    assert str(npz) in warning and fragment in warning


@pytest.mark.parametrize("metrics,fragment", [([1, 2], "holds a list"), ({"method": "icp"}, "lacks ['test']"),
                                              ({"method": "icp", "test": 3}, "lacks ['test']")])
def test_a_cache_entry_with_bad_metrics_is_deleted(tmp_path, caplog, metrics, fragment):
    npz = tmp_path / "key.npz"
    _write(npz, _entry_arrays())
    npz.with_suffix(".json").write_text(json.dumps(metrics))
    assert load_registration(npz, ("FB",), SUBJECTS, "a") is None and not npz.exists()
    assert fragment in caplog.text and str(npz) in caplog.text


def test_a_good_cache_entry_is_used(tmp_path, caplog):
    npz = tmp_path / "key.npz"
    _write(npz, _entry_arrays())
    write_metrics(npz.with_suffix(".json"), {"method": "icp", "test": {}})
    registered, metrics = load_registration(npz, ("FB",), SUBJECTS, "a")
    assert list(registered.subject_ids) == list(SUBJECTS) and metrics["method"] == "icp"
    assert npz.exists() and "unusable" not in caplog.text


# ---------------------------------------------------------------------------------- 2. run directories
@pytest.mark.parametrize("config_name,overrides", [("train", []), ("eval", ["run=/some/run"])])
def test_runs_started_in_the_same_second_get_different_directories(monkeypatch, config_name, overrides):
    class SameInstant:          # the clock of both runs stands still: only the suffix tells them apart
        @staticmethod
        def now():
            from datetime import datetime
            return datetime(2024, 5, 1, 12, 30, 45, 123456)

    monkeypatch.setattr(pf, "datetime", SameInstant)
    first, second = (_compose(overrides, config_name, hydra=True) for _ in range(2))
    assert str(first.hydra.run.dir) != str(second.hydra.run.dir)
    assert str(first.hydra.sweep.dir) != str(second.hydra.sweep.dir)
    assert "2024-05-01_12-30-45-123456_" in str(first.hydra.run.dir)
    # within one run every use gives the same directory (the resolver is cached)
    assert str(first.hydra.run.dir) == str(first.hydra.run.dir)
    assert str(first.hydra.sweep.dir).rsplit("/", 1)[1].endswith(str(first.hydra.run.dir).rsplit("_", 1)[1])


def test_run_ids_sort_by_start_time():
    ids = [pf.run_id() for _ in range(50)]
    assert sorted(ids) == ids and len(set(ids)) == len(ids)
    assert re.fullmatch(r"\d{4}-\d\d-\d\d_\d\d-\d\d-\d\d-\d{6}_[0-9a-f]{4}", ids[0])


@pytest.mark.parametrize("output", pf.RUN_OUTPUTS)
def test_a_run_refuses_a_directory_holding_another_runs_outputs(tmp_path, no_dataset, output):
    cfg = _run_config(tmp_path)
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / output).write_text("{}")
    with pytest.raises(KneeFMError, match="already holds another run's outputs") as err:
        no_dataset(cfg)
    assert str(tmp_path / "run") in str(err.value) and output in str(err.value)


def test_hydras_own_files_do_not_count_as_another_run(tmp_path):
    run = tmp_path / "run"
    (run / ".hydra").mkdir(parents=True)                 # written by Hydra before the job starts
    (run / ".hydra" / "config.yaml").write_text("{}")
    (run / "train.log").write_text("")
    assert pf.check_output_dir(run) == run


def test_eval_refuses_to_write_into_a_train_run(tmp_path):
    from kneefm.runs.evaluate import evaluate

    run = tmp_path / "run"
    run.mkdir()
    (run / "run.yaml").write_text("{}")
    _write(run / "registered.npz", _entry_arrays())
    cfg = _compose([f"run={run}", f"paths.output_dir={run}", f"paths.log_dir={tmp_path / 'logs'}"], "eval")
    with pytest.raises(KneeFMError, match="already holds another run's outputs"):
        evaluate(cfg)


# ---------------------------------------------------------------------------------- 3. preflight
def test_a_missing_checkpoint_is_reported_before_any_work(tmp_path, no_dataset):
    missing = tmp_path / "nope.ckpt"
    with pytest.raises(KneeFMError, match=r"model.ckpt_path names no file") as err:
        no_dataset(_run_config(tmp_path, "method=fmnet", f"model.ckpt_path={missing}"))
    assert str(missing) in str(err.value)
    assert not (tmp_path / "data").exists()                       # no phantom, no cache


def test_a_checkpoint_that_is_a_directory_is_reported(tmp_path, no_dataset):
    with pytest.raises(KneeFMError, match="is a directory, not a checkpoint file"):
        no_dataset(_run_config(tmp_path, "method=deep_fmap", f"model.ckpt_path={tmp_path}"))


def test_a_readable_checkpoint_passes(tmp_path):
    ckpt = tmp_path / "model.ckpt"
    ckpt.write_bytes(b"\x00")
    pf.check_checkpoint(OmegaConf.create({"ckpt_path": str(ckpt)}))
    pf.check_checkpoint(OmegaConf.create({"ckpt_path": None}))
    pf.check_checkpoint(None)


def _blocked(tmp_path: Path) -> Path:
    """A path that cannot be created, even by root: a regular file sits where a folder must be."""
    (tmp_path / "a_file").write_text("")
    return tmp_path / "a_file" / "sub"


@pytest.mark.parametrize("setting,what", [("paths.output_dir", "output directory (paths.output_dir)"),
                                          ("paths.cache_dir", "cache directory (paths.cache_dir)"),
                                          ("data.root", "folder of the phantom (paths.data_dir)")])
def test_a_folder_that_cannot_be_created_is_named_before_any_work(tmp_path, no_dataset, setting, what):
    blocked = _blocked(tmp_path)
    target = blocked / "phantom" if setting == "data.root" else blocked
    with pytest.raises(KneeFMError, match=re.escape(f"cannot create or write the {what}")) as err:
        no_dataset(_run_config(tmp_path, f"{setting}={target}"))
    assert str(blocked) in str(err.value)


def test_a_folder_without_write_permission_is_named(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    real = pf.tempfile.NamedTemporaryFile

    def denied(*args, dir=None, **kwargs):       # chmod means nothing to root: deny as the OS would
        if Path(dir) == cache:
            raise PermissionError(13, "Permission denied", str(dir))
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(pf.tempfile, "NamedTemporaryFile", denied)
    with pytest.raises(KneeFMError, match=re.escape(f"{cache}: cannot create or write the cache directory "
                                                    "(paths.cache_dir) (Permission denied)")):
        pf.check_writable_dir(cache, "cache directory (paths.cache_dir)")


def test_a_sound_run_passes_every_check_and_reaches_the_dataset(tmp_path, monkeypatch):
    import kneefm.runs.train as train

    class Reached(Exception):
        pass

    def reached(*args, **kwargs):
        raise Reached

    monkeypatch.setattr(train, "build_dataset", reached)
    with pytest.raises(Reached):
        train.run(_run_config(tmp_path, "method=fmnet"))
    assert (tmp_path / "run").is_dir() and (tmp_path / "data" / "cache").is_dir()


def _train(tmp_path: Path, *overrides: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "train.py", f"paths.data_dir={tmp_path / 'data'}", *overrides],
                          cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=300)


def _one_error_line(proc: subprocess.CompletedProcess) -> str:
    """The single ``kneefm: error:`` line of a run that failed as a user's mistake (exit 2)."""
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("kneefm: error: "), proc.stderr
    return lines[0]


def test_train_py_with_a_missing_checkpoint_is_one_line_before_the_phantom(tmp_path):
    proc = _train(tmp_path, "method=fmnet", "model.ckpt_path=/nonexistent", f"paths.log_dir={tmp_path / 'logs'}")
    line = _one_error_line(proc)
    assert "/nonexistent" in line and "model.ckpt_path" in line
    assert not (tmp_path / "data").exists()                        # nothing generated, nothing cached


def test_train_py_with_a_run_directory_that_cannot_be_created_is_one_line(tmp_path):
    proc = _train(tmp_path, f"paths.log_dir={_blocked(tmp_path)}")   # Hydra would fail with an OSError
    line = _one_error_line(proc)
    assert str(_blocked(tmp_path)) in line and "run directory (hydra.run.dir" in line


# ---------------------------------------------------------------------------------- 4. config schema
BAD_SETTINGS = [
    (["ssm.variance=2"], "ssm.variance=2 is out of range: expected a number in (0, 1]"),
    (["ssm.cca_reg=-0.1"], "ssm.cca_reg=-0.1 is out of range: expected a number in [0, 1]"),
    (["ssm.n_modes=0"], "ssm.n_modes=0 is out of range: expected an integer >= 1, or null"),
    (["ssm.distance=max"], "ssm.distance=max is not one of the choices: expected one of mean | rms"),
    (["ssm.fit.form=exact"], "ssm.fit.form=exact is not one of the choices: expected one of map | paper"),
    (["ssm.models=[{method:pca,scheme:joint}]"], "ssm.models[0].scheme=joint is not one of the choices"),
    (["ssm.specificity.n_modes=[1,0]"], "ssm.specificity.n_modes[1]=0 is out of range"),
    (["ssm.figures.sds=[]"], "ssm.figures.sds=[] is empty: expected a non-empty list"),
    (["ssm.variance=nan"], "ssm.variance=nan is not a number"),
    (["method=fmnet", "model.supervision=gtt"],
     "model.supervision=gtt is not one of the choices: expected one of icp | gt"),
    (["method=fmnet", "model.train_vertices=some"], "model.train_vertices=some is not one of the choices"),
    (["method=fmnet", "model.solver=svd"],
     "model.solver=svd is not one of the choices: expected one of lstsq | procrustes"),
    (["method=fmnet", "model.n_train_subjects=1"],
     "model.n_train_subjects=1 is out of range: expected an integer >= 2"),
    (["method=fmnet", "model.n_samples=2.5"], "model.n_samples=2.5 is not an integer"),
    (["method=fmnet", "model.optimizer.lr=0"], "model.optimizer.lr=0 is out of range: expected a number > 0"),
    (["method=fmnet", "model/extractor=gcn", "model.extractor.name=gat"], "model.extractor.name=gat is not one of"),
    (["method=deep_fmap", "model.loss=l2"], "model.loss=l2 is not one of the choices: expected one of unsupervised | "),
    (["method=deep_fmap", "model.inputs=[xyz,curvature]"], "model.inputs[1]=curvature is not one of the choices"),
    (["method=deep_fmap", "model.pointmap=nn"], "model.pointmap=nn is not one of the choices"),
    (["method=deep_fmap", "model.partial_area_ratio=1.5"], "model.partial_area_ratio=1.5 is out of range"),
    (["method=deep_fmap", "model.net.dropout=1"],
     "model.net.dropout=1 is not one of the choices: expected one of true | false"),
    (["method=deep_fmap", "model.augment_rotation_deg=270"], "model.augment_rotation_deg=270 is out of range"),
    (["method=fm_procrustes", "method.params.refine=smooth"], "method.params.refine=smooth is not one of the choices"),
    (["method=fm_optimization", "method.params.alpha=-1"], "method.params.alpha=-1 is out of range"),
    (["method=icp", "+method.params.max_rotation_deg=720"], "method.params.max_rotation_deg=720 is out of range"),
    (["shape.k=0"], "shape.k=0 is out of range: expected an integer >= 1"),
    (["shape.smooth_sigma_mm=-1"], "shape.smooth_sigma_mm=-1 is out of range"),
    (["torch_threads=0"], "torch_threads=0 is out of range"),
    (["data.kind=csv"], "data.kind=csv is not one of the choices: expected one of phantom | folder"),
    (["data.knee_side=up"], "data.knee_side=up is not one of the choices: expected one of right | left"),
    (["data.unknown_labels=loud"],
     "data.unknown_labels=loud is not one of the choices: expected one of error | warn | ignore"),
    (["data.test_fraction=1"], "data.test_fraction=1 is out of range: expected a number in [0, 1)"),
    (["data.spacing=[0.6,0,0.7]"], "data.spacing[1]=0 is out of range"),
    (["data.plate_variation=wild"], "data.plate_variation=wild is not one of the choices"),
    (["data=folder", "data.root=/x", "data.max_subjects=0"], "data.max_subjects=0 is out of range"),
    (["descriptor.params.radius_rel=0"], "descriptor.params.radius_rel=0 is out of range"),
    (["n_jobs=0"], "n_jobs=0 is out of range: expected a worker count >= 1, or -1"),
    (["n_jobs=two"], "n_jobs=two is not an integer"),
    (["method=fm_procrustes", "method.params.k=60"], "method.params.k=60 exceeds shape.k=50"),
    (["method=fm_optimization", "+method.params.zoomout_k_max=80"], "method.params.zoomout_k_max=80 exceeds shape.k=50"),
    (["method=deep_fmap", "model.k_eig=128"], "model.k_eig=128 exceeds shape.k=50"),
]


@pytest.mark.parametrize("overrides,message", BAD_SETTINGS, ids=lambda v: " ".join(v) if isinstance(v, list) else "")
def test_a_bad_setting_is_named_with_its_value_and_what_is_allowed(overrides, message):
    with pytest.raises(KneeFMError) as err:
        validate_config(_compose(overrides))
    assert message in str(err.value)


def test_a_bad_setting_fails_before_any_work(tmp_path, no_dataset):
    with pytest.raises(KneeFMError, match=re.escape("ssm.variance=2 is out of range")):
        no_dataset(_run_config(tmp_path, "ssm.variance=2", "callbacks.ssm=null"))
    with pytest.raises(KneeFMError, match="model.supervision=gtt"):
        no_dataset(_run_config(tmp_path, "method=fmnet", "model.supervision=gtt"))


@pytest.mark.parametrize("overrides", [[f"method={m}"] for m in METHODS] + [
    ["experiment=fmnet_quick"], ["method=fmnet", "model/extractor=edgeconv", "model.supervision=gt"],
    ["data=phantom_realistic", "method=deep_fmap"], ["data=folder", "data.root=/d"], ["data=oai_zib", "data.root=/d"],
    ["descriptor=wks"], ["trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2", "method=fmnet"]],
    ids=lambda o: " ".join(o))
def test_the_default_settings_pass(overrides):
    validate_config(_compose(overrides))


def test_every_rule_names_a_setting_a_run_has():
    """A rule whose key was renamed in the yaml would check nothing: every key of the tables is in
    some composed config, or is a parameter of the code that reads it (optional settings)."""
    from kneefm.correspondence.icp import rigid_icp
    from kneefm.correspondence.matchers import FunctionalMapMatcher, OptimizationMatcher, SmoothDeformationStage
    from kneefm.ssm.rpca import robust_low_rank

    configs = [_compose(o) for o in ([f"method={m}"] for m in METHODS)]
    configs += [_compose(["method=fmnet", "model/extractor=gcn"])]
    configs += [_compose([f"data={layout}", "data.root=/d"]) for layout in ("folder", "meshes")]
    optional = {"method.params": {*inspect.signature(FunctionalMapMatcher).parameters,
                                  *inspect.signature(OptimizationMatcher).parameters,
                                  *inspect.signature(SmoothDeformationStage.init_deformation).parameters,
                                  *inspect.signature(rigid_icp).parameters},
                "ssm.rpca": set(inspect.signature(robust_low_rank).parameters),
                "data": {"unknown_labels"}}        # a key the data layer adds
    def is_optional(key: str) -> bool:
        return any(key.startswith(f"{group}.") and key[len(group) + 1:].split(".")[0] in names
                   for group, names in optional.items())

    for key in [*RUN_OPTIONS, *(f"ssm.{k}" for k in SSM_OPTIONS)]:
        assert is_optional(key) or any(list(values_at(cfg, key)) for cfg in configs), f"no config has {key}"
