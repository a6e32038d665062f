"""Correspondences that do not move when the scan does: a property test for every matcher.

A subject moved rigidly and with its vertices relabelled is the same anatomy; its registered
points (``subject.verts[t2s]`` for every template vertex) must move with it, to within 0.05 mm.

* **Translations of any size and every relabelling of the vertices**: every registered method,
  exactly (centroids are aligned, every sample and score is keyed on geometry, descriptors and
  networks act per vertex).
* **Rotations of any angle**: every registered method, since every rigid alignment starts from
  the alignment of the two shapes' knee anchors (:mod:`kneefm.correspondence.knee_frame`), not
  from the scanner's axes. The anchors here are samples of each shape's own surface (in a run: of
  its subject's femur and tibia); they move with the shape, as a scan's bones do. With
  ``align_frame="scanner"`` (the former default) a rotated subject does move the map, which is
  checked too, so that the test can fail.

The pairs: a non-symmetric bumpy surface as template and a smoothly deformed (non-isometric)
re-meshing of it as subject, so that no method gets the trivial identity map; and two voxel shapes
meshed as label maps are, whose distances tie exactly in places (Open3D's farthest-point sampling
broke such ties by vertex index). Networks are untrained but
seeded: invariance is a property of the pipeline, not of what the weights learned.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from kneefm.correspondence.matchers import get_matcher, matcher_class, registered_methods
from kneefm.descriptors.registry import compute_descriptor
from kneefm.geometry.knee_anchor import sample_anchor_points
from kneefm.geometry.shape import Shape
from kneefm.geometry.meshing import MeshingParams, mask_to_mesh
from tests.helpers.meshes import bumpy_surface, decimate, make, rotation

TOLERANCE_MM = 0.05
K = 20


def _deformation(x: np.ndarray) -> np.ndarray:
    """A smooth non-isometric deformation (local stretch up to ~8 %), mm -> mm."""
    return x * (1.0 + 0.08 * np.c_[np.sin(x[:, 1] / 15.0), np.cos(x[:, 2] / 12.0), np.sin(x[:, 0] / 20.0)])


def _decimated_pair() -> tuple[Shape, Shape]:
    v, f = bumpy_surface(resolution=60, seed=2)
    vt, ft = decimate(v, f, 6000)       # ~3000 and ~2500 vertices: more than the refinement samples
    vs, fs = decimate(v, f, 5000)       # (1000 template, 2000 subject vertices), so sampling is exercised
    return make(vt, ft, k=K), make(_deformation(vs) + np.array([3.0, -2.0, 1.0]), fs, k=K)


def _voxel_mesh(radii, bump_centre, spacing=1.0) -> Shape:
    """A voxel ellipsoid with a bump meshed as label maps are (:func:`mask_to_mesh`: marching
    cubes, smoothing, decimation to 6000 faces: more vertices than the 2000 refinement samples): distances on such meshes tie exactly, and a tie
    must not be broken by vertex index."""
    shape = (72, 60, 50)
    grids = np.meshgrid(*[np.arange(n) * spacing for n in shape], indexing="ij")
    centre = np.asarray(shape) * spacing / 2
    r = sum(((g - c) / rad) ** 2 for g, c, rad in zip(grids, centre, radii))
    bump = sum((g - c - b) ** 2 for g, c, b in zip(grids, centre, bump_centre)) <= 8.0 ** 2
    v, f = mask_to_mesh((r <= 1.0) | bump, np.diag([spacing] * 3 + [1.0]), MeshingParams(target_faces=6000))
    return make(v, f, k=K)


def _voxel_pair() -> tuple[Shape, Shape]:
    return (_voxel_mesh((30.0, 24.0, 19.0), (18.0, 14.0, 6.0)),
            _voxel_mesh((31.5, 23.0, 20.0), (19.0, 12.0, 8.0)))


PAIRS = {"decimated": _decimated_pair, "voxel": _voxel_pair}


def _with_anchor(shape: Shape) -> Shape:
    """The shape with knee anchor points: a farthest-point sample of its own surface."""
    return dataclasses.replace(shape, anchor=sample_anchor_points(shape.verts, 600))


@pytest.fixture(scope="module", params=list(PAIRS))
def pair(request) -> tuple[Shape, Shape]:
    return tuple(_with_anchor(s) for s in PAIRS[request.param]())


def moved(shape: Shape, M: np.ndarray, perm: np.ndarray) -> Shape:
    """``shape`` moved by the rigid 4×4 ``M`` with vertex ``i`` relabelled ``perm[i]`` (its spectrum
    relabelled too: the same eigenbasis, as an eigensolver would return up to signs)."""
    def relabel(a):
        out = np.empty_like(a)
        out[perm] = a
        return out

    R, t = M[:3, :3], M[:3, 3]
    anchor = None if shape.anchor is None else shape.anchor @ R.T + t
    return dataclasses.replace(shape, verts=relabel(shape.verts @ R.T + t), normals=relabel(shape.normals @ R.T),
                               anchor=anchor,
                               faces=perm[shape.faces], vertex_areas=relabel(shape.vertex_areas),
                               evecs=relabel(shape.evecs))


def _shot(shape: Shape) -> np.ndarray:
    return compute_descriptor("shot", shape, None, radius_rel=0.10)


def _fmnet(template: Shape):
    from kneefm.models.fmnet import FMNet
    from kneefm.models.matcher import FMNetMatcher

    torch.manual_seed(0)
    net = FMNet("resmlp", dict(in_dim=352, width=32, n_blocks=1))
    return FMNetMatcher(net, k=K)


def _deep_fmap(template: Shape):
    from kneefm.models.deep_fmap import DeepFMapMatcher, DeepFMapNet, TemplateFrame, input_width

    inputs = ("xyz", "normals", "wks")
    torch.manual_seed(0)
    net = DeepFMapNet(input_width(inputs), width=16, out_dim=16, n_blocks=2)
    return DeepFMapMatcher(net, inputs, TemplateFrame.of(template), k_eig=K, k=K)


def _deep_fmap_fitted(template: Shape):
    """deep_fmap with its registration fitted by a smooth deformation (its run default)."""
    matcher = _deep_fmap(template)
    matcher.deform_basis = 15
    return matcher


#: how to build each registered method for the test (untrained networks for the learned ones)
BUILDERS = {
    "icp": lambda template: get_matcher("icp"),
    "fm_procrustes": lambda template: get_matcher("fm_procrustes", k=K),
    "fm_optimization": lambda template: get_matcher("fm_optimization", k=K, max_iter=50),
    "fmnet": _fmnet,
    "deep_fmap": _deep_fmap,
}
#: every method, and the optional stages that change where the points land
VARIANTS = {**BUILDERS, "deep_fmap, deformation fit": _deep_fmap_fitted,
            "icp, deformation fit": lambda template: get_matcher("icp", deform_basis=15)}


def registered_points(matcher, template: Shape, subject: Shape) -> np.ndarray:
    """``subject.verts[t2s]`` (n_T, 3) of the matcher's template -> subject map."""
    needs = matcher_class(matcher.name).needs_descriptors
    desc = (_shot(template), _shot(subject)) if needs else (None, None)
    return subject.verts[matcher.match(template, subject, *desc).t2s]


def test_every_registered_method_is_tested():
    assert set(BUILDERS) == set(registered_methods())


def _drift(matcher, template, subject, M, perm) -> np.ndarray:
    """Distance (mm) per template vertex between the registered points on ``subject`` and those on
    its moved, relabelled copy with the motion undone."""
    before = registered_points(matcher, template, subject)
    after = registered_points(matcher, template, moved(subject, M, perm))
    Minv = np.linalg.inv(M)
    return np.linalg.norm(after @ Minv[:3, :3].T + Minv[:3, 3] - before, axis=1)


@pytest.mark.parametrize("method", list(VARIANTS))
@pytest.mark.parametrize("seed", [0, 1])
def test_registered_points_move_with_a_translated_relabelled_subject(pair, method, seed):
    template, subject = pair
    rng = np.random.default_rng(seed)
    M = np.eye(4)
    M[:3, 3] = rng.uniform(-80.0, 80.0, 3)                  # scanner offsets are tens of mm
    perm = rng.permutation(subject.n_verts)
    drift = _drift(VARIANTS[method](template), template, subject, M, perm)
    assert drift.max() <= TOLERANCE_MM, f"{method}: mean {drift.mean():.3f} mm, max {drift.max():.3f} mm"


def _rigid_motion(seed: int, low_deg: float, high_deg: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    M = np.eye(4)
    M[:3, :3] = rotation(rng.normal(size=3), rng.uniform(low_deg, high_deg))
    M[:3, 3] = rng.uniform(-60.0, 60.0, 3)
    return M


@pytest.mark.parametrize("method", list(VARIANTS))
@pytest.mark.parametrize("seed", [0, 1])
def test_registered_points_move_with_a_rotated_subject(pair, method, seed):
    """Random rotations (10-180° about a random axis), translations and relabelling: the registered
    points follow, for every method, since alignments start in the knee frame."""
    template, subject = pair
    M = _rigid_motion(seed, 10.0, 180.0)
    perm = np.random.default_rng(seed + 7).permutation(subject.n_verts)
    drift = _drift(VARIANTS[method](template), template, subject, M, perm)
    assert drift.max() <= TOLERANCE_MM, f"{method}: mean {drift.mean():.3f} mm, max {drift.max():.3f} mm"


def test_the_scanner_frame_is_not_rotation_invariant(pair):
    """The control: started from the scanner's axes, the ICP does not follow a 90° turn."""
    template, subject = pair
    M = _rigid_motion(3, 90.0, 90.0)
    perm = np.random.default_rng(3).permutation(subject.n_verts)
    drift = _drift(get_matcher("icp", align_frame="scanner"), template, subject, M, perm)
    assert drift.mean() > 1.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_icp_with_the_equivariant_start_moves_with_a_rotated_subject(pair, seed):
    """Without anchors (scanner frame), ``rotation_search_deg`` makes the ICP start itself
    rotation-equivariant (up to 25°, the scan-to-scan range of knee MRI)."""
    template, subject = (dataclasses.replace(s, anchor=None) for s in pair)
    M = _rigid_motion(seed, 10.0, 25.0)
    M[:3, 3] /= 2.0
    perm = np.random.default_rng(seed).permutation(subject.n_verts)
    matcher = get_matcher("icp", rotation_search_deg=(30.0, 60.0, 90.0), align_frame="scanner")
    drift = _drift(matcher, template, subject, M, perm)
    assert drift.max() <= TOLERANCE_MM, f"mean {drift.mean():.3f} mm, max {drift.max():.3f} mm"
