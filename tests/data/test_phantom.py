"""Tests of the synthetic knee phantom (small config: 1 mm voxels, 3 subjects)."""

from __future__ import annotations

import json

import nibabel as nib
import numpy as np
import pytest
from scipy import ndimage

from kneefm.data.phantom import (KneeAnatomy, PhantomConfig, PhantomGroundTruth, SubjectDeformation,
                                 generate_phantom, generate_subject, sample_canonical_surface)
from kneefm.data.phantom import generator as generator_module
from kneefm.data.phantom.deformation import rotation_from_vector
from kneefm.data.phantom.population import MAX_GRADIENT, _fov_check_points
from kneefm.errors import KneeFMError
from kneefm.structures import DEFAULT_LABELS

SMALL = dict(n_subjects=3, seed=3, spacing=(1.0, 1.0, 1.0), pathology_fraction=0.34, test_fraction=0.34)


@pytest.fixture(scope="module")
def phantom(tmp_path_factory):
    root = tmp_path_factory.mktemp("phantom")
    generate_phantom(root, **SMALL)
    return root


def _load(root, folder, sid):
    img = nib.load(str(root / folder / f"{sid}.nii.gz"))
    return np.asarray(img.dataobj), img.affine


def _dice(a, b):
    return 2.0 * (a & b).sum() / (a.sum() + b.sum())


def _healthy_ids(root):
    meta = json.loads((root / "phantom.json").read_text())
    return [s for s, m in meta["subjects"].items() if not m["pathology"]]


# --- layout, determinism, idempotency -------------------------------------------------------

def test_layout_readable_by_nibabel(phantom):
    cfg = PhantomConfig(**SMALL)
    split = json.loads((phantom / "split.json").read_text())
    ids = sorted(split["train"] + split["test"])
    assert ids == ["phantom_000", "phantom_001", "phantom_002"] and split["test"]
    labels, affine = _load(phantom, "images", "phantom_000")
    assert labels.dtype == np.uint8 and labels.shape == cfg.shape == (120, 120, 120)
    np.testing.assert_allclose(affine, cfg.affine)
    assert np.abs(affine[:3, 3]).max() > 1.0  # realistic non-zero origin
    np.testing.assert_allclose(affine[:3, :3], np.diag(cfg.spacing))
    # the volume is centred on image_center
    centre = affine @ np.r_[(np.array(labels.shape) - 1) / 2.0, 1.0]
    np.testing.assert_allclose(centre[:3], cfg.image_center)
    meta = json.loads((phantom / "phantom.json").read_text())
    kinds = [m["pathology_kind"] for m in meta["subjects"].values()]
    assert sum(k is not None for k in kinds) == 1
    assert PhantomGroundTruth.is_phantom(phantom) and not PhantomGroundTruth.is_phantom(phantom / "images")


def test_generate_subject_is_deterministic_and_seed_dependent():
    cfg = PhantomConfig(**SMALL)
    a = generate_subject(1, cfg)
    b = generate_subject(1, cfg)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    for k in a[3]:
        np.testing.assert_array_equal(a[3][k], b[3][k])
    c = generate_subject(1, PhantomConfig(**{**SMALL, "seed": 4}))
    assert (a[0] != c[0]).mean() > 0.005


def test_idempotent_and_parallel_identical(phantom, tmp_path, monkeypatch):
    calls = []
    original = generator_module._write_subject

    def counting(root, index, config):
        calls.append(index)
        return original(root, index, config)

    monkeypatch.setattr(generator_module, "_write_subject", counting)
    mtime = (phantom / "images" / "phantom_001.nii.gz").stat().st_mtime_ns
    generate_phantom(phantom, **SMALL)
    assert calls == []
    assert (phantom / "images" / "phantom_001.nii.gz").stat().st_mtime_ns == mtime
    # n_jobs does not change the result nor the recorded settings
    generate_phantom(phantom, **SMALL, n_jobs=2)
    assert calls == []
    # a missing file is regenerated alone, identical to before (n_jobs=2 uses joblib workers)
    before = _load(phantom, "autoseg", "phantom_002")[0]
    (phantom / "autoseg" / "phantom_002.nii.gz").unlink()
    generate_phantom(phantom, **SMALL)
    assert calls == [2]
    np.testing.assert_array_equal(_load(phantom, "autoseg", "phantom_002")[0], before)
    monkeypatch.setattr(generator_module, "_write_subject", original)
    other = generate_phantom(tmp_path / "p", **SMALL, n_jobs=2)
    for sid in ("phantom_000", "phantom_001", "phantom_002"):
        np.testing.assert_array_equal(_load(other, "images", sid)[0], _load(phantom, "images", sid)[0])
    assert not list((tmp_path / "p").rglob(".*tmp*"))  # no temporary files left behind


def test_config_validation():
    with pytest.raises(KneeFMError, match="spacing"):
        PhantomConfig(spacing=(0.6, -1.0, 0.7))
    with pytest.raises(KneeFMError, match="pathology_fraction"):
        PhantomConfig(pathology_fraction=1.5)
    with pytest.raises(KneeFMError, match="index"):
        generate_subject(5, PhantomConfig(**SMALL))


# --- anatomy of the label maps ----------------------------------------------------------------

def test_each_structure_present_and_one_component(phantom):
    for sid in ("phantom_000", "phantom_001", "phantom_002"):
        labels, _ = _load(phantom, "images", sid)
        assert set(np.unique(labels)) == {0, 1, 2, 3, 4, 5}
        for name, value in DEFAULT_LABELS.items():
            _, n = ndimage.label(labels == value)
            assert n == 1, f"{sid} {name}: {n} components"
        # nothing on the outer voxel layer, so every structure meshes to a closed surface
        assert not labels[[0, -1]].any() and not labels[:, [0, -1]].any() and not labels[:, :, [0, -1]].any()


def test_femoral_cartilage_meshes_to_closed_surface(phantom):
    from skimage.measure import marching_cubes

    labels, _ = _load(phantom, "images", "phantom_000")
    verts, faces, _, _ = marching_cubes((labels == DEFAULT_LABELS["FC"]).astype(np.float32), 0.5)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts % 2 == 0)  # every edge is shared by faces in pairs: no boundary


def test_cartilage_thickness_in_range(phantom):
    """Mean thickness = volume / (area / 2) of the sheet; max = 2 x max inscribed distance."""
    from skimage.measure import marching_cubes, mesh_surface_area

    labels, _ = _load(phantom, "images", "phantom_000")
    for name in ("FC", "TCM", "TCL"):
        mask = labels == DEFAULT_LABELS[name]
        verts, faces, _, _ = marching_cubes(mask.astype(np.float32), 0.5)
        mean_thickness = mask.sum() / (mesh_surface_area(verts, faces) / 2.0)  # 1 mm voxels
        assert 1.3 < mean_thickness < 3.5, (name, mean_thickness)
        max_thickness = 2.0 * ndimage.distance_transform_edt(mask).max() - 1.0  # minus one voxel
        assert 1.5 <= max_thickness <= 3.5 * 1.3 + 1.0, (name, max_thickness)


def test_no_contacts_between_structures_and_cartilage_on_bone(phantom):
    cube = np.ones((3, 3, 3), bool)
    for sid in ("phantom_000", "phantom_001", "phantom_002"):
        labels, _ = _load(phantom, "images", sid)
        m = {n: labels == v for n, v in DEFAULT_LABELS.items()}
        femoral = ndimage.binary_dilation(m["FC"] | m["FB"], cube)
        assert not (femoral & (m["TCM"] | m["TCL"] | m["TB"])).any(), sid
        for cart, bone in (("FC", "FB"), ("TCM", "TB"), ("TCL", "TB")):
            assert (ndimage.binary_dilation(m[bone], cube) & m[cart]).sum() > 0.2 * m[cart].sum()
            dist_to_bone = ndimage.distance_transform_edt(~m[bone])[m[cart]]
            assert np.quantile(dist_to_bone, 0.99) <= 3.5 * 1.3 + 1.0, (sid, cart)


def test_medial_and_lateral_compartments(phantom):
    """Canonical medial side is x < 0: TCM lies medial of TCL in canonical coordinates."""
    gt = PhantomGroundTruth(phantom)
    labels, affine = _load(phantom, "images", "phantom_000")
    for name, sign in (("TCM", -1), ("TCL", 1)):
        vox = np.argwhere(labels == DEFAULT_LABELS[name])
        q = gt.to_canonical(vox @ affine[:3, :3].T + affine[:3, 3], "phantom_000")
        assert sign * np.median(q[:, 0]) > 10.0


# --- ground truth -----------------------------------------------------------------------------

def test_fixed_point_inverse_matches_closed_form():
    """Pure scaling + rigid pose has the closed-form inverse x = R (s q) + c + t."""
    R = rotation_from_vector([0.1, -0.05, 0.08])
    d = SubjectDeformation(np.array([5.0, -3.0, 2.0]), R, np.array([1.0, 2.0, -4.0]),
                           np.array([1.1, 0, 0, 0, 0]))
    q = np.random.default_rng(0).uniform(-50, 50, size=(100, 3))
    np.testing.assert_allclose(d.canonical_to_world(q), 1.1 * q @ R.T + d.center + d.translation, atol=1e-7)
    np.testing.assert_allclose(d.world_to_canonical(d.canonical_to_world(q)), q, atol=1e-7)


def test_round_trip_and_map_consistency(phantom):
    gt = PhantomGroundTruth(phantom)
    cfg = PhantomConfig(**SMALL)
    x = np.random.default_rng(1).uniform(-55, 55, size=(2000, 3)) + np.asarray(cfg.image_center)
    for sid in gt.subject_ids:
        back = gt.from_canonical(gt.to_canonical(x, sid), sid)
        assert np.abs(back - x).max() < 0.1
        assert np.abs(back - x).max() < 1e-5
    y = gt.map_points(x, "phantom_000", "phantom_001")
    np.testing.assert_allclose(gt.map_points(y, "phantom_001", "phantom_000"), x, atol=1e-5)
    np.testing.assert_allclose(gt.map_points(x, "phantom_002", "phantom_002"), x, atol=1e-5)
    with pytest.raises(KneeFMError):
        gt.to_canonical(x[:, :2], "phantom_000")
    with pytest.raises(KneeFMError):
        gt.to_canonical(x, "phantom_999")


def test_deformation_gradient_bounded(phantom):
    gt = PhantomGroundTruth(phantom)
    pts = _fov_check_points(60.0, step=11.0) + 0.37
    for sid in gt.subject_ids:
        d = gt.deformation(sid)
        b = d.pose_free(pts + d.center)
        J = d.displacement_jacobian(b)
        assert np.linalg.norm(J, ord=2, axis=(1, 2)).max() <= MAX_GRADIENT + 0.02
        assert np.linalg.det(np.eye(3) + J).min() > 0.2


@pytest.mark.parametrize("structure", ["FB", "TB"])
def test_canonical_surface_maps_onto_subject_boundary(phantom, structure):
    gt = PhantomGroundTruth(phantom)
    sid = _healthy_ids(phantom)[0]
    labels, affine = _load(phantom, "images", sid)
    mask = labels == DEFAULT_LABELS[structure]
    signed = ndimage.distance_transform_edt(~mask) - ndimage.distance_transform_edt(mask)  # voxels
    q = sample_canonical_surface(structure, 400, seed=2, z_range=(-35.0, 35.0))
    assert len(q) > 200
    np.testing.assert_allclose(KneeAnatomy().field(structure, *q.T), 0.0, atol=1e-3)
    x = gt.from_canonical(q, sid)
    vox = (x - affine[:3, 3]) @ np.linalg.inv(affine[:3, :3]).T
    d = np.abs(ndimage.map_coordinates(signed, vox.T, order=1))
    assert np.quantile(d, 0.95) <= 1.0 and d.max() <= 2.0, (np.quantile(d, 0.95), d.max())
    # a wrong subject's map does not fit as well: the test can fail
    other = [s for s in gt.subject_ids if s != sid][0]
    vox_o = (gt.from_canonical(q, other) - affine[:3, 3]) @ np.linalg.inv(affine[:3, :3]).T
    d_o = np.abs(ndimage.map_coordinates(signed, vox_o.T, order=1))
    assert d_o.mean() > 2.0 * d.mean()


def test_population_varies_beyond_rigid(phantom):
    """Poses differ, and after the best rigid fit of true correspondences mm residuals remain."""
    gt = PhantomGroundTruth(phantom)
    ids = gt.subject_ids
    rot = [gt.deformation(s).rotation for s in ids]
    angles = [np.degrees(np.arccos(np.clip((np.trace(rot[i].T @ rot[j]) - 1) / 2, -1, 1)))
              for i in range(3) for j in range(i + 1, 3)]
    assert max(angles) > 3.0
    shifts = [np.linalg.norm(gt.deformation(s).translation) for s in ids]
    assert max(shifts) > 3.0
    q = sample_canonical_surface("FB", 600, seed=5, z_range=(-35.0, 35.0))
    residuals = []
    for i in range(3):
        for j in range(i + 1, 3):
            a, b = gt.from_canonical(q, ids[i]), gt.from_canonical(q, ids[j])
            a0, b0 = a - a.mean(0), b - b.mean(0)
            u, _, vt = np.linalg.svd(a0.T @ b0)
            D = np.diag([1, 1, np.sign(np.linalg.det(u @ vt))])
            residuals.append(np.linalg.norm(a0 @ (u @ D @ vt) - b0, axis=1).mean())
    assert max(residuals) > 1.5, residuals


def test_autoseg_realistic_errors(phantom):
    for sid in ("phantom_000", "phantom_001"):
        labels, _ = _load(phantom, "images", sid)
        auto, affine = _load(phantom, "autoseg", sid)
        np.testing.assert_allclose(affine, _load(phantom, "images", sid)[1])
        assert auto.shape == labels.shape and auto.dtype == np.uint8
        dice = {n: _dice(labels == v, auto == v) for n, v in DEFAULT_LABELS.items()}
        assert all(d < 0.995 for d in dice.values()), dice
        assert 0.75 < np.mean(list(dice.values())) < 0.97, dice
        assert min(dice.values()) > 0.5, dice
        n_components = sum(ndimage.label(auto == v)[1] for v in DEFAULT_LABELS.values())
        assert n_components > 5  # islands / fragments that the true labels do not have


# --- rasterisation against brute force ----------------------------------------------------------

def test_trilinear_helpers_match_scipy():
    from kneefm.data.phantom.rasterize import gather_trilinear, interpolation_matrix, upsample

    rng = np.random.default_rng(0)
    shape, factor = (13, 10, 8), 3
    mats, cshape = zip(*(interpolation_matrix(n, factor) for n in shape))
    coarse = rng.normal(size=cshape).astype(np.float32)
    fine = np.stack(np.meshgrid(*(np.arange(n) for n in shape), indexing="ij"), -1).reshape(-1, 3)
    ref = ndimage.map_coordinates(coarse.astype(np.float64), (fine / factor).T, order=1)
    np.testing.assert_allclose(upsample(coarse, list(mats)).ravel(), ref, atol=1e-5)
    np.testing.assert_allclose(gather_trilinear(coarse[..., None], fine, factor)[:, 0], ref, atol=1e-5)


def test_coarse_to_fine_rasterisation_matches_exact_evaluation():
    """coarse_factor=1 evaluates the implicit functions exactly at every voxel (the reference)."""
    from kneefm.data.phantom.population import sample_subject
    from kneefm.data.phantom.rasterize import rasterize_subject

    cfg = PhantomConfig(**{**SMALL, "spacing": (1.2, 1.2, 1.4)})
    anatomy, deformation = sample_subject(0, 3, "osteophytes", np.asarray(cfg.image_center), rotation_deg=10,
                                          translation_mm=10, rbf_count=8, rbf_sigma_mm=22, rbf_amplitude_mm=3,
                                          half_fov=60)
    fast = rasterize_subject(anatomy, deformation, cfg.affine, cfg.shape, coarse_factor=cfg.coarse_factor)
    assert cfg.coarse_factor == 2
    exact = rasterize_subject(anatomy, deformation, cfg.affine, cfg.shape, coarse_factor=1)
    for name, value in DEFAULT_LABELS.items():
        a, b = fast == value, exact == value
        assert (a ^ b).sum() <= 0.01 * b.sum(), (name, (a ^ b).sum(), b.sum())


# --- implicit primitives ----------------------------------------------------------------------

def test_implicit_primitives_against_closed_forms():
    from kneefm.data.phantom.anatomy import plateau_height
    from kneefm.data.phantom.implicit import ellipsoid, smax, smin

    rng = np.random.default_rng(0)
    p = rng.normal(size=(500, 3)) * 20
    r = np.linalg.norm(p, axis=1)
    np.testing.assert_allclose(ellipsoid(*p.T, (0, 0, 0), (7.0, 7.0, 7.0)), r - 7.0, atol=1e-9)  # a sphere
    # points on an ellipsoid's surface have value 0 and unit gradient norm is approached there
    u = p / r[:, None]
    radii = np.array([16.0, 30.0, 22.0])
    surf = u * radii
    surf = surf / np.linalg.norm(surf / radii, axis=1, keepdims=True)
    np.testing.assert_allclose(ellipsoid(*surf.T, (0, 0, 0), radii), 0.0, atol=1e-9)
    a, b = rng.normal(size=100), rng.normal(size=100) + 10.0
    np.testing.assert_allclose(smin(a, b, 2.0), np.minimum(a, b))
    np.testing.assert_allclose(smax(a, b, 2.0), np.maximum(a, b))
    assert np.all(smin(a, a, 2.0) <= a)  # the blend only adds material
    x, y = rng.uniform(-30, 30, size=(2, 200))
    h, gx, gy = plateau_height(x, y)
    eps = 1e-5
    np.testing.assert_allclose(gx, (plateau_height(x + eps, y)[0] - plateau_height(x - eps, y)[0]) / (2 * eps), atol=1e-6)
    np.testing.assert_allclose(gy, (plateau_height(x, y + eps)[0] - plateau_height(x, y - eps)[0]) / (2 * eps), atol=1e-6)
