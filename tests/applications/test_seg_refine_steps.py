"""Per-step breakdown of the segmentation refinement (experiments/fig11_12_table3_segmentation)."""

import itertools

import numpy as np
import pytest

from experiments.fig11_12_table3_segmentation import STAGES, step_rows, steps_table


def _surface(mask):
    """Brute-force surface: voxels of ``mask`` with a face-neighbour outside it (outside the grid counts)."""
    p = np.pad(mask, 1)
    inner = np.ones_like(mask)
    for ax, sh in itertools.product(range(3), (-1, 1)):
        inner &= np.roll(p, sh, axis=ax)[1:-1, 1:-1, 1:-1]
    return np.argwhere(mask & ~inner).astype(float)


def _reference(m, ref):
    """Dice and the directed maximal surface distances by brute force (identity affine, mm = voxels)."""
    dice = 2 * (m & ref).sum() / (m.sum() + ref.sum())
    a, b = _surface(m), _surface(ref)
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    return dice, d.min(1).max(), d.min(0).max()


def _case():
    """Two structures with a model equal to the truth; the segmentation has, for label 2, an
    enclosed cavity (step 1) and a far island (step 2); for label 1, a one-voxel spike (step 3)."""
    shape = (24, 24, 30)
    gt = np.zeros(shape, np.uint8)
    gt[4:16, 4:16, 4:12] = 2
    gt[2:20, 2:20, 14:20] = 1
    seg = gt.copy()
    seg[9:11, 9:11, 7:9] = 0          # enclosed cavity, 8 voxels of the truth
    seg[20:22, 20:22, 20:22] = 2      # island, 8 voxels, does not touch the model
    seg[10, 10, 20:28] = 1            # spike on top of structure 1, 8 voxels
    return seg, gt.copy(), gt


def test_step_rows_match_brute_force_and_hand_values():
    seg, model, gt = _case()
    labels = {"A": 1, "B": 2}
    rows = step_rows(seg, model, gt, labels, np.eye(4))
    assert [(r["structure"], r["stage"]) for r in rows] == [(s, st) for s in labels for st in STAGES]
    by = {(r["structure"], r["stage"]): r for r in rows}
    # expected masks after each stage, by hand
    a0 = seg == 1
    b0, b1 = seg == 2, (seg == 2) | (gt == 2)
    b2 = gt == 2
    expected = {("A", "initial"): a0, ("A", "step 1"): a0, ("A", "steps 1-2"): a0, ("A", "steps 1-3"): gt == 1,
                ("B", "initial"): b0, ("B", "step 1"): b1, ("B", "steps 1-2"): b2, ("B", "steps 1-3"): b2}
    for key, m in expected.items():
        ref = gt == labels[key[0]]
        d, sg, gs = _reference(m, ref)
        r = by[key]
        assert r["dice"] == pytest.approx(d), key
        assert r["max_seg_to_gt"] == pytest.approx(sg), key
        assert r["max_gt_to_seg"] == pytest.approx(gs), key
        assert r["hausdorff"] == pytest.approx(max(sg, gs)), key
    # hand values: the island's far corner (21, 21, 21) is sqrt(6^2 + 6^2 + 10^2) from the box's
    # corner (15, 15, 11); the spike tip is 8 above the top face; the top-face voxel under the
    # spike stops being surface, so the truth is 1 mm from the segmentation's surface there.
    assert by[("B", "initial")]["hausdorff"] == pytest.approx(np.sqrt(172.0))
    assert by[("B", "initial")]["dice"] == pytest.approx(2 * 1144 / (1152 + 1152))
    assert by[("B", "step 1")]["added"] == 8 and by[("B", "step 1")]["added_in_gt"] == 8
    assert by[("B", "steps 1-2")]["removed"] == 8 and by[("B", "steps 1-2")]["removed_in_gt"] == 0
    assert by[("B", "steps 1-2")]["hausdorff"] == 0.0 and by[("B", "steps 1-2")]["dice"] == 1.0
    assert by[("A", "initial")]["max_seg_to_gt"] == 8.0 and by[("A", "initial")]["max_gt_to_seg"] == 1.0
    assert by[("A", "steps 1-3")]["removed"] == 8 and by[("A", "steps 1-3")]["removed_in_gt"] == 0
    assert by[("A", "steps 1-3")]["hausdorff"] == 0.0
    assert by[("A", "steps 1-2")]["removed"] == 0 and by[("A", "step 1")]["added"] == 0
    # counts are per step, not cumulative since the initial mask
    assert by[("B", "steps 1-2")]["added"] == 0 and by[("B", "steps 1-3")]["removed"] == 0


def test_step_rows_skip_empty_structures_and_table_means():
    seg, model, gt = _case()
    rows = step_rows(seg, model, gt, {"A": 1, "C": 7}, np.eye(4))
    assert {r["structure"] for r in rows} == {"A"}
    two = [{"config": "pca-exact", **r, "structure": "FC"} for r in rows]
    two += [{**r, "hausdorff": r["hausdorff"] + 2.0, "removed": r["removed"] + 4} for r in two]
    table = steps_table(two, ["pca-exact"])
    assert [r["stage"] for r in table] == list(STAGES)
    for t, r in zip(table, rows):
        assert t["n"] == 2
        assert t["hausdorff"] == pytest.approx(r["hausdorff"] + 1.0)
        assert t["removed"] == pytest.approx(r["removed"] + 2.0)
