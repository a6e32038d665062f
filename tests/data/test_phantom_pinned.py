"""Pinned content of the phantom: generated subjects must stay bit for bit what they were.

The phantom's label maps, simulated automatic segmentations and ground truth are what every
published number is measured on, so a speed-up of the generator (or anything it calls) must not
change a single voxel or float. The SHA-256 digests below were computed with the code BEFORE the
generator speed-up (git HEAD of kneefm issue 13, ``generate_subject`` unchanged since), on the
small 1 mm grid (both error presets) and on the full default grid (subject 0). Regenerate them only for an intended, documented
change of the phantom's content (and bump ``PHANTOM_VERSION``). They are of numpy's AVX2 code path
(:data:`ABOVE_AVX2`): on an AVX-512 machine numpy's SIMD functions round differently in the last
bit and a few voxels of some subjects differ, so a phantom generated there is not bit for bit the
one generated on an AVX2 machine.

The fast voxel helpers of :mod:`kneefm.data.phantom.voxel_ops` are also tested against
``scipy.ndimage`` (the brute-force reference) on random masks, edges and empty masks included.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from scipy import ndimage

from kneefm.data.phantom.voxel_ops import CUBE, bounding_box, crop_box, cube_dilate, cube_erode
from kneefm.data.plausibility import label_statistics

SMALL = dict(n_subjects=3, seed=3, spacing=(1.0, 1.0, 1.0), pathology_fraction=0.34, test_fraction=0.34)


def subject_digest(labels, autoseg, affine, gt) -> str:
    """SHA-256 over name, dtype, shape and bytes of every array ``generate_subject`` returns."""
    h = hashlib.sha256()
    arrays = {"labels": labels, "autoseg": autoseg, "affine": affine, **{f"gt/{k}": v for k, v in gt.items()}}
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


PINNED = {
    # (config overrides, subject index): digest computed with the pre-speed-up code
    ("small", 0): "3a0431d5ba1dff9bbbe3cb91b36282cd2f456106f826fc0e0ca67e4b35f86009",
    ("small", 1): "e0d971a4928995a9829c0a0907f47b805aa56d684a2d55c30e4eae31af97a07d",
    ("small-realistic", 2): "b6d7267798abc0ba36b6e1d2029350653068b443ab3b3a6b3de3bf6dde065e98",
    ("default", 0): "cc3881f5001be78bb8262ba513b6a7b7e16ce3228ea2698e9a0ed8bad2954773",
}
CONFIGS = {"small": SMALL,
           "small-realistic": {**SMALL, "plate_variation": "realistic", "autoseg_errors": "realistic"},
           "default": {}}


#: numpy's SIMD dispatch targets above AVX2. Its transcendental functions round differently in the
#: last bit on AVX-512 (measured: on an AVX-512 machine two of the four subjects differ), so the
#: digests are of the AVX2 code path: the generation runs in a subprocess with these disabled
#: (``NPY_DISABLE_CPU_FEATURES``; a no-op where the machine lacks them).
ABOVE_AVX2 = "X86_V4 AVX512_ICL AVX512_SPR"

_DIGESTS = """
import json, sys
from numpy._core._multiarray_umath import __cpu_features__
from kneefm.data.phantom import PhantomConfig, generate_subject
from tests.data.test_phantom_pinned import CONFIGS, PINNED, subject_digest
if not __cpu_features__.get("X86_V3"):
    print(json.dumps(None)); sys.exit()
print(json.dumps({f"{c}/{i}": subject_digest(*generate_subject(i, PhantomConfig(**CONFIGS[c]))) for c, i in PINNED}))
"""


@pytest.fixture(scope="module")
def avx2_digests() -> dict[str, str]:
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, NPY_DISABLE_CPU_FEATURES=ABOVE_AVX2, PYTHONPATH=str(root))
    out = subprocess.run([sys.executable, "-c", _DIGESTS], cwd=root, env=env, capture_output=True, text=True,
                         timeout=600, check=True)
    digests = json.loads(out.stdout.strip().splitlines()[-1])
    if digests is None:
        pytest.skip("this CPU has no AVX2: the pinned digests are of numpy's AVX2 code path")
    return digests


@pytest.mark.parametrize("config,index", list(PINNED))
def test_generated_subject_matches_pinned_digest(config, index, avx2_digests):
    assert avx2_digests[f"{config}/{index}"] == PINNED[(config, index)]


# --- the fast voxel helpers against scipy.ndimage (brute-force reference) -----------------------------

def _random_masks():
    rng = np.random.default_rng(7)
    for shape in [(1, 1, 1), (1, 4, 5), (2, 3, 1), (7, 8, 9), (20, 15, 11)]:
        for p in (0.0, 0.03, 0.5, 0.95, 1.0):
            yield rng.random(shape) < p
    blob = np.zeros((30, 31, 32), bool)          # one blob touching a face of the grid
    blob[0:6, 10:20, 25:32] = True
    yield blob
    single = np.zeros((9, 9, 9), bool)
    single[4, 0, 8] = True
    yield single


@pytest.mark.parametrize("mask", list(_random_masks()), ids=lambda m: f"{m.shape}-{int(m.sum())}")
def test_voxel_helpers_equal_ndimage(mask):
    np.testing.assert_array_equal(cube_dilate(mask), ndimage.binary_dilation(mask, CUBE))
    np.testing.assert_array_equal(cube_dilate(mask, 2), ndimage.binary_dilation(mask, CUBE, iterations=2))
    np.testing.assert_array_equal(cube_erode(mask), ndimage.binary_erosion(mask, CUBE))
    ref = ndimage.find_objects(mask.astype(np.uint8))
    assert bounding_box(mask) == (ref[0] if ref else None)
    box = crop_box(mask, 2)
    if ref:
        assert box == tuple(slice(max(s.start - 2, 0), min(s.stop + 2, n)) for s, n in zip(ref[0], mask.shape))
    else:
        assert box is None


def test_largest_component_against_full_grid_labelling():
    from kneefm.data.phantom.rasterize import largest_component

    rng = np.random.default_rng(3)
    faces = ndimage.generate_binary_structure(3, 1)
    for p in (0.0, 0.2, 0.35, 0.6):
        mask = rng.random((12, 13, 14)) < p
        lab, n = ndimage.label(mask, structure=faces)
        ref = mask if n <= 1 else lab == np.bincount(lab.ravel())[1:].argmax() + 1
        np.testing.assert_array_equal(largest_component(mask), ref)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.int16, np.int32])
def test_label_statistics_against_brute_force(dtype):
    rng = np.random.default_rng(5)
    labels = np.zeros((10, 11, 12), dtype)
    labels[2:7, 3:5, 1:12] = 3
    labels[rng.random(labels.shape) < 0.02] = 9
    labels[0, 0, 0] = 1
    ref = {}
    for v in range(1, 10):
        where = np.argwhere(labels == v)
        if len(where):
            ref[v] = (len(where), tuple(int(e) for e in where.max(0) - where.min(0) + 1))
    assert label_statistics(labels) == ref


def test_rbf_squared_distance_same_bits_as_axis_sum():
    """``SubjectDeformation.displacement`` sums the three squared coordinate differences left to
    right instead of ``(diff * diff).sum(-1)``: the same bits (the reverse grouping is not, so this
    test can tell the two apart)."""
    from kneefm.data.phantom.deformation import SubjectDeformation

    rng = np.random.default_rng(11)
    b = rng.standard_normal((5000, 3)) * 40
    d = SubjectDeformation(rbf_centers=rng.standard_normal((8, 3)) * 20, rbf_weights=rng.standard_normal((8, 3)))
    diff = b[:, None, :] - d.rbf_centers[None]
    sq = diff * diff
    g = np.exp(-sq.sum(-1) / (2.0 * d.rbf_sigma ** 2))
    d0 = SubjectDeformation(rbf_centers=np.zeros((0, 3)), rbf_weights=np.zeros((0, 3)))
    ref = d0.displacement(b) + g @ d.rbf_weights
    assert np.array_equal(d.displacement(b), ref)
    other = sq[..., 0] + (sq[..., 1] + sq[..., 2])
    assert not np.array_equal(other, sq.sum(-1))
