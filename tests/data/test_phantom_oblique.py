"""Phantom subjects on their own oblique voxel grids (``PhantomConfig.grid_rotation_deg``)."""

import json

import numpy as np
import pytest

from kneefm.data.io import read_label_map
from kneefm.data.phantom import PhantomConfig, PhantomGroundTruth, generate_phantom
from kneefm.errors import KneeFMError

SMALL = dict(n_subjects=2, seed=4, spacing=(1.0, 1.0, 1.0), autoseg=False)


@pytest.fixture(scope="module")
def pair_of_phantoms(tmp_path_factory):
    straight = generate_phantom(tmp_path_factory.mktemp("straight"), PhantomConfig(**SMALL))
    oblique = generate_phantom(tmp_path_factory.mktemp("oblique"), PhantomConfig(**SMALL, grid_rotation_deg=20.0))
    return straight, oblique


def _turn_deg(A: np.ndarray, B: np.ndarray) -> float:
    R = (A[:3, :3] / np.linalg.norm(A[:3, :3], axis=0)) @ (B[:3, :3] / np.linalg.norm(B[:3, :3], axis=0)).T
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def test_each_subject_has_its_own_grid_and_the_same_anatomy(pair_of_phantoms):
    straight, oblique = pair_of_phantoms
    turns = []
    for sid in ("phantom_000", "phantom_001"):
        a, b = read_label_map(straight / "images" / f"{sid}.nii.gz"), read_label_map(oblique / "images" / f"{sid}.nii.gz")
        turns.append(_turn_deg(np.asarray(b.affine), np.asarray(a.affine)))
        np.testing.assert_allclose(PhantomGroundTruth(oblique).affine(sid), b.affine, atol=1e-5)
        # the same femur in the world: its voxel centres' centroid and volume agree to a voxel
        for lm_a, lm_b in ((a, b),):
            ca = np.argwhere(np.asarray(lm_a.labels) == 1) @ np.asarray(lm_a.affine)[:3, :3].T + np.asarray(lm_a.affine)[:3, 3]
            cb = np.argwhere(np.asarray(lm_b.labels) == 1) @ np.asarray(lm_b.affine)[:3, :3].T + np.asarray(lm_b.affine)[:3, 3]
            assert abs(len(ca) - len(cb)) / len(ca) < 0.08          # the field of view cuts the shafts otherwise
            assert np.linalg.norm(np.median(ca, 0) - np.median(cb, 0)) < 4.0
        # ground truth is unchanged by the grid: the same canonical point maps to the same world point
        q = np.array([[0.0, 0.0, 0.0], [10.0, -5.0, 8.0]])
        np.testing.assert_allclose(PhantomGroundTruth(oblique).from_canonical(q, sid),
                                   PhantomGroundTruth(straight).from_canonical(q, sid), atol=1e-9)
    assert 0.0 < min(turns) and max(turns) <= 20.0 + 1e-6 and turns[0] != turns[1]


def test_grid_rotation_enters_phantom_json_only_when_set(pair_of_phantoms):
    straight, oblique = pair_of_phantoms
    assert "grid_rotation_deg" not in json.loads((straight / "phantom.json").read_text())["config"]
    assert json.loads((oblique / "phantom.json").read_text())["config"]["grid_rotation_deg"] == 20.0
    assert np.array_equal(PhantomConfig(**SMALL).subject_affine(1), PhantomConfig(**SMALL).affine)
    with pytest.raises(KneeFMError, match="grid_rotation_deg"):
        PhantomConfig(**SMALL, grid_rotation_deg=60.0)
