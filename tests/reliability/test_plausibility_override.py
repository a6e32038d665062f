"""The plausibility bounds can be set per dataset (``data.plausibility``; kneefm.data.plausibility):
a structure outside the default range is accepted with a wider one and a default-valid one refused
with a narrower one, the extent bound moves, a structure's volume check can be turned off, a bad
value is one error naming the setting (the same from the config check and from the reader), every
error for an implausible structure names the setting, and without the option nothing changes."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from omegaconf import OmegaConf

from kneefm.data.folder import LabelMapFolder
from kneefm.data.meshes import MeshFolder
from kneefm.data.plausibility import (DEFAULT_PLAUSIBILITY, MIN_EXTENT_VOXELS, VOLUME_BOUNDS_MM3, Plausibility,
                                      structure_problem)
from kneefm.errors import KneeFMError
from kneefm.runs.config_schema import validate_config
from kneefm.runs.datasets import build_dataset
from kneefm.structures import DEFAULT_LABELS, STRUCTURES
from tests.data.test_layouts_meshes import write_mesh_folder
from tests.reliability.test_label_maps import blocky_knee, write_folder
from tests.reliability.test_runs import _compose

TCM = DEFAULT_LABELS["TCM"]


def small_plate_knee():
    """:func:`blocky_knee` (2 mm voxels: 8 mm^3 each) with a medial plate of 12 voxels in a
    3 x 3 x 3 box: 96 mm^3, just under the default 100 mm^3, every other structure plausible."""
    labels, affine = blocky_knee()
    corner = np.argwhere(labels == TCM).min(axis=0)
    labels[labels == TCM] = 0
    x, y, z = corner
    labels[x, y:y + 3, z:z + 3] = TCM                       # one 3 x 3 layer: 9 voxels
    labels[x + 1, y + 1, z + 1] = labels[x + 2, y + 1, z + 1] = labels[x + 2, y + 2, z + 2] = TCM
    assert np.count_nonzero(labels == TCM) == 12
    return labels, affine


def _folder(root, labels, **kwargs) -> LabelMapFolder:
    return LabelMapFolder(write_folder(root, {"knee": labels}), **kwargs)


# -- volume ranges --------------------------------------------------------------------------------
def test_a_plate_just_under_the_default_range_is_refused_naming_the_setting(tmp_path):
    ds = _folder(tmp_path, small_plate_knee()[0])
    message = (r"knee\.nii\.gz, structure TCM: volume 96 mm\^3 \(12 voxels of 8 mm\^3\) is outside the plausible "
               r"range 100 - 15,000 mm\^3 for the medial tibial cartilage: check the label mapping \(data\.labels\) "
               r"and the units of the voxel size in the file's header; if your data are meant to be like this .*set "
               r"the range with data\.plausibility\.volume_mm3\.TCM=\[lo,hi\] \(or turn the check off with "
               r"data\.plausibility\.volume_mm3\.TCM=false\)")
    with pytest.raises(KneeFMError, match=message):
        ds.structure_mask(ds.read("knee"), "TCM")
    with pytest.raises(KneeFMError, match="1 problem"):
        ds.check_structures(STRUCTURES)


@pytest.mark.parametrize("tcm", [[50, 15000], [50.0, 20000.5], False, "off"])
def test_a_widened_or_switched_off_range_accepts_it(tmp_path, tcm):
    ds = _folder(tmp_path, small_plate_knee()[0], plausibility={"volume_mm3": {"TCM": tcm}})
    ds.check_structures(STRUCTURES)
    assert np.count_nonzero(ds.structure_mask(ds.read("knee"), "TCM")) == 12
    assert ds.plausibility.volume_mm3["TCM"] == (None if tcm in (False, "off") else tuple(map(float, tcm)))
    assert ds.plausibility.volume_mm3["TCL"] == VOLUME_BOUNDS_MM3["TCL"]      # a structure not named keeps its own


def test_a_narrowed_range_refuses_a_default_valid_structure(tmp_path):
    labels = blocky_knee()[0]                                                  # femoral cartilage 1,728 mm^3
    _folder(tmp_path / "default", labels).check_structures(STRUCTURES)
    ds = _folder(tmp_path / "narrow", labels, plausibility={"volume_mm3": {"FC": [2000, 60000]}})
    with pytest.raises(KneeFMError, match=r"structure FC: volume 1,728 mm\^3 .* outside the plausible range "
                                          r"2,000 - 60,000 mm\^3 for the femoral cartilage"):
        ds.check_structures(STRUCTURES)
    with pytest.raises(KneeFMError, match="2,000 - 60,000"):
        ds.structure_mask(ds.read("knee"), "FC")
    ds.structure_mask(ds.read("knee"), "FB")                                  # the others keep their ranges


# -- extent ---------------------------------------------------------------------------------------
def _sheet_knee():
    """:func:`blocky_knee` with a femoral cartilage one slice thick (39 x 12 x 1 voxels, 3.7 mL)."""
    labels, _ = blocky_knee(omit=("FC",))
    labels[1:40, 1:13, 13] = DEFAULT_LABELS["FC"]
    return labels


def test_min_extent_lowered_accepts_a_sheet_and_raised_refuses_a_cube(tmp_path):
    with pytest.raises(KneeFMError, match=r"spans only 1 voxel\(s\) along array axis 2 .*at least 3 are needed.*"
                                          r"lower data\.plausibility\.min_extent_voxels"):
        _folder(tmp_path / "default", _sheet_knee()).check_structures(["FC"])
    ds = _folder(tmp_path / "thin", _sheet_knee(), plausibility={"min_extent_voxels": 1})
    ds.check_structures(["FC"])
    ds.structure_mask(ds.read("knee"), "FC")
    ds = _folder(tmp_path / "thick", blocky_knee()[0], plausibility={"min_extent_voxels": 7})
    with pytest.raises(KneeFMError, match=r"structure FC: the structure spans only 6 voxel\(s\) along array axis 0 "
                                          r"\(bounding box 6 x 6 x 6 voxels; at least 7 are needed"):
        ds.structure_mask(ds.read("knee"), "FC")
    ds.structure_mask(ds.read("knee"), "FB")                                  # 12 voxels wide


# -- meshes ---------------------------------------------------------------------------------------
def test_mesh_volumes_use_the_same_ranges(tmp_path):
    root = write_mesh_folder(tmp_path, ids=("a", "b"), structures=("TCM",))  # ellipsoids of ~500 mm^3
    MeshFolder(root).check_structures(["TCM"])
    with pytest.raises(KneeFMError) as err:
        MeshFolder(root, plausibility={"volume_mm3": {"TCM": [600, 15000]}}).check_structures(["TCM"])
    text = str(err.value)
    assert "2 problem(s) in the meshes" in text and "outside the plausible range 600 - 15,000 mm^3" in text
    assert "set the range with data.plausibility.volume_mm3.TCM=[lo,hi]" in text
    MeshFolder(root, plausibility={"volume_mm3": {"TCM": False}}).check_structures(["TCM"])


# -- bad values -----------------------------------------------------------------------------------
BAD_VALUES = [
    ({"volume_mm3": {"FC": [5, 1]}}, "data.plausibility.volume_mm3.FC=[5, 1] is not a range (lo must be below hi): "
                                     "expected [lo, hi] in mm^3 with 0 < lo < hi"),
    ({"volume_mm3": {"FC": [100, 100]}}, "data.plausibility.volume_mm3.FC=[100, 100] is not a range"),
    ({"volume_mm3": {"FC": [0, 100]}}, "data.plausibility.volume_mm3.FC=[0, 100] is out of range (both bounds must "
                                       "be positive and finite)"),
    ({"volume_mm3": {"FC": [-5, 100]}}, "data.plausibility.volume_mm3.FC=[-5, 100] is out of range"),
    ({"volume_mm3": {"FC": [1, float("inf")]}}, "data.plausibility.volume_mm3.FC=[1, inf] is out of range"),
    ({"volume_mm3": {"FC": [1, float("nan")]}}, "data.plausibility.volume_mm3.FC=[1, nan] is out of range"),
    ({"volume_mm3": {"FC": [1, 2, 3]}}, "data.plausibility.volume_mm3.FC=[1, 2, 3] is not a range [lo, hi]"),
    ({"volume_mm3": {"FC": 5000}}, "data.plausibility.volume_mm3.FC=5000 is not a range [lo, hi]"),
    ({"volume_mm3": {"FC": "wide"}}, "data.plausibility.volume_mm3.FC=wide is not a range [lo, hi]"),
    ({"volume_mm3": {"FC": True}}, "data.plausibility.volume_mm3.FC=true is not a range [lo, hi]"),
    ({"volume_mm3": {"FC": ["a", 5]}}, "data.plausibility.volume_mm3.FC=[a, 5] is not a range of two numbers"),
    ({"volume_mm3": {"XX": [1, 2]}}, "names unknown structure(s) XX: expected a mapping of structures "
                                     "(FB | TB | FC | TCM | TCL)"),
    ({"volume_mm3": [1, 2]}, "data.plausibility.volume_mm3=[1, 2] is not a mapping"),
    ({"min_extent_voxels": 0}, "data.plausibility.min_extent_voxels=0 is out of range: expected an integer >= 1, "
                               "or null (the default, 3)"),
    ({"min_extent_voxels": 2.5}, "data.plausibility.min_extent_voxels=2.5 is not an integer"),
    ({"min_extent_voxels": True}, "data.plausibility.min_extent_voxels=true is not an integer"),
    ({"min_extent": 2}, "data.plausibility={min_extent: 2} has unknown key(s) min_extent: expected a mapping with "
                        "the keys volume_mm3 | min_extent_voxels"),
    ("strict", "data.plausibility=strict is not a mapping"),
]


@pytest.mark.parametrize("value,message", BAD_VALUES, ids=lambda v: str(v)[:40])
def test_a_bad_value_is_one_error_naming_the_setting(tmp_path, value, message):
    root = write_folder(tmp_path, {"knee": blocky_knee()[0]})
    with pytest.raises(KneeFMError) as err:
        LabelMapFolder(root, plausibility=value)
    assert message in str(err.value)
    cfg = _compose(["data=folder", f"data.root={root}"])
    OmegaConf.set_struct(cfg, False)
    cfg.data.plausibility = value
    with pytest.raises(KneeFMError) as schema_err:                  # the run's config check says the same
        validate_config(cfg)
    assert str(schema_err.value) == str(err.value)


@pytest.mark.parametrize("override,message", [
    ("data.plausibility.volume_mm3.TCM=[5,1]", "data.plausibility.volume_mm3.TCM=[5, 1] is not a range"),
    ("data.plausibility.volume_mm3.TCM=[0,1]", "data.plausibility.volume_mm3.TCM=[0, 1] is out of range"),
    ("data.plausibility.min_extent_voxels=0", "data.plausibility.min_extent_voxels=0 is out of range"),
    ("+data.plausibility.volume_mm3.PAT=[1,2]", "names unknown structure(s) PAT"),
])
def test_a_bad_command_line_value_fails_the_config_check(override, message):
    with pytest.raises(KneeFMError) as err:
        validate_config(_compose(["data=folder", "data.root=/d", override]))
    assert message in str(err.value)


# -- the config, end to end -----------------------------------------------------------------------
@pytest.mark.parametrize("data", ["folder", "meshes", "nnunet", "oai_zib", "oai_zib_mhd", "ski10", "phantom",
                                  "phantom_realistic", "phantom_autoseg_realistic"])
def test_every_data_config_has_the_option_at_its_defaults(data):
    cfg = _compose([f"data={data}", "data.root=/d"])
    assert Plausibility.from_config(OmegaConf.to_container(cfg.data.plausibility)) == DEFAULT_PLAUSIBILITY
    validate_config(cfg)


def test_the_command_line_override_reaches_the_dataset(tmp_path, caplog):
    root = write_folder(tmp_path, {"a": small_plate_knee()[0], "b": blocky_knee()[0]},
                        split={"train": ["a"], "test": ["b"]})
    cfg = _compose(["data=folder", f"data.root={root}"])
    validate_config(cfg)
    with pytest.raises(KneeFMError, match=r"a\.nii\.gz, subject a, structure TCM: volume 96 mm\^3 .*"
                                          r"data\.plausibility\.volume_mm3\.TCM=\[lo,hi\]"):
        build_dataset(cfg.data).check_structures(STRUCTURES)
    cfg = _compose(["data=folder", f"data.root={root}", "data.plausibility.volume_mm3.TCM=[50,20000]",
                    "data.plausibility.min_extent_voxels=2"])
    validate_config(cfg)
    with caplog.at_level(logging.INFO, logger="kneefm.data.plausibility"):
        ds = build_dataset(cfg.data)
    assert ds.plausibility == Plausibility({**VOLUME_BOUNDS_MM3, "TCM": (50.0, 20000.0)}, 2)
    assert any("plausibility bounds set by data.plausibility: TCM: volume 50 - 20,000 mm^3 (default 100 - 15,000); "
               "min_extent_voxels: 2 (default 3)" in r.getMessage() for r in caplog.records)
    ds.check_structures(STRUCTURES)
    ds.structure_mask(ds.read("a"), "TCM")


# -- without the option ---------------------------------------------------------------------------
def test_without_the_option_the_checks_are_the_defaults(tmp_path, caplog):
    assert Plausibility() == DEFAULT_PLAUSIBILITY == Plausibility.from_config(None) == Plausibility.from_config(
        {"volume_mm3": {s: None for s in STRUCTURES}, "min_extent_voxels": None})
    assert DEFAULT_PLAUSIBILITY.volume_mm3 == VOLUME_BOUNDS_MM3 and DEFAULT_PLAUSIBILITY.changes() == []
    assert DEFAULT_PLAUSIBILITY.min_extent_voxels == MIN_EXTENT_VOXELS
    for args in [("TCM", 12, (3, 3, 3), 8.0), ("FC", 468, (39, 12, 1), 8.0), ("FB", 1728, (12, 12, 12), 8.0)]:
        assert structure_problem(*args) == structure_problem(*args, Plausibility.from_config({}))
    write_folder(tmp_path, {"a": blocky_knee()[0]})
    cfg = {"kind": "folder", "root": str(tmp_path), "labels": dict(DEFAULT_LABELS)}   # a run record from before
    with caplog.at_level(logging.INFO, logger="kneefm.data.plausibility"):
        assert build_dataset(cfg).plausibility == DEFAULT_PLAUSIBILITY
        assert build_dataset({**cfg, "plausibility": None}).plausibility == DEFAULT_PLAUSIBILITY
    assert not caplog.records
