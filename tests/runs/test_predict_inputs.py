"""Bridging a new subject's knee side and tibial-label convention to a model (kneefm.runs.predict_inputs)."""

from __future__ import annotations

import numpy as np
import pytest

from kneefm.data.io import LabelMap
from kneefm.errors import KneeFMError
from kneefm.runs.predict_inputs import plate_values, prepare_input

VALUES = {"FB": 1, "TB": 3}
STRUCTURES = ("FB", "TB", "TCM", "TCL")


def _two_plates(label: int = 4) -> LabelMap:
    """Bone label 1 and two separate cartilage blobs of one label; world x = voxel index i (mm)."""
    labels = np.zeros((20, 8, 8), dtype=np.int16)
    labels[1:4, 1:4, 1:4] = 1
    labels[3:7, 4:7, 4:7] = label      # small x: lateral on a right knee
    labels[12:18, 4:7, 4:7] = label    # large x: medial on a right knee
    return LabelMap(labels, np.eye(4), "knee.nii.gz")


def test_right_knee_split_gives_the_larger_x_plate_to_tcm_and_writes_one_label_back():
    lm = _two_plates()
    knee, values = prepare_input(lm, VALUES, STRUCTURES, "right", "right", 4)
    assert not knee.mirrored and values["FB"] == 1 and values["TB"] == 3
    tcm, tcl = values["TCM"], values["TCL"]
    assert len({1, 3, 4, tcm, tcl}) == 5                                  # stand-ins the input does not use
    assert (knee.labels == tcm).sum() == 6 * 9 and np.all(knee.labels[12:18, 4:7, 4:7] == tcm)
    assert np.all(knee.labels[3:7, 4:7, 4:7] == tcl)
    np.testing.assert_array_equal(knee.output_labels(knee.labels), lm.labels)


def test_a_left_knee_is_mirrored_onto_a_right_model_and_its_results_reflected_back():
    lm = _two_plates()
    knee, values = prepare_input(lm, VALUES, STRUCTURES, "L", "right", 4)
    assert knee.mirrored and knee.side == "left"
    np.testing.assert_array_equal(knee.affine, np.diag([-1.0, 1, 1, 1]) @ lm.affine)
    # mirrored, a left knee's medial plate (smaller x as scanned) has the larger mirrored x: TCM
    assert np.all(knee.labels[3:7, 4:7, 4:7] == values["TCM"])
    pts = np.array([[5.0, 1.0, 2.0], [-3.0, 0.0, 1.0], [0.0, 4.0, 0.0]])
    faces = np.array([[0, 1, 2]])
    back, back_faces = knee.output_mesh(pts, faces)
    np.testing.assert_array_equal(back, pts * [-1, 1, 1])
    np.testing.assert_array_equal(back_faces, faces[:, ::-1])              # reflected normals turned out again
    n_model = np.cross(pts[1] - pts[0], pts[2] - pts[0])
    n_back = np.cross(back[back_faces[0, 1]] - back[back_faces[0, 0]], back[back_faces[0, 2]] - back[back_faces[0, 0]])
    np.testing.assert_allclose(n_back, n_model * [-1, 1, 1])               # the normal reflected, not flipped


def test_model_plate_values_are_used_when_the_run_has_them_and_nothing_is_split_without_a_label():
    assert plate_values({"TCM": 4, "TCL": 5}, 9, np.array([0, 1, 9])) == {"TCM": 4, "TCL": 5}
    assert plate_values({"FB": 1}, 2, np.array([0, 1, 2, 3])) == {"TCM": 4, "TCL": 5}
    lm = _two_plates()
    knee, values = prepare_input(lm, {"FB": 1, "TCM": 4}, ("FB", "TCM"), "right", "right", None)
    assert knee.split_label is None and values == {"FB": 1, "TCM": 4} and knee.labels is lm.labels


def test_bad_side_or_absent_split_label_is_a_clear_error():
    lm = _two_plates()
    with pytest.raises(KneeFMError, match="knee.nii.gz"):
        prepare_input(lm, VALUES, STRUCTURES, "up", "right", 4)
    with pytest.raises(KneeFMError, match="label 7 .* is absent"):
        prepare_input(lm, VALUES, STRUCTURES, "right", "right", 7)
