"""``ssm_report`` against the kneefm.ssm functions and against known generative models."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.helpers.registered import generative_registered, sphere_registered

from kneefm.analysis import SSMParams, analyse, key_metrics, ssm_report
from kneefm.analysis.reconstruction_dice import to_world
from kneefm.errors import KneeFMError
from kneefm.evaluation import dice, voxelize_mesh
from kneefm.ssm import (build_models, compactness, fit_shape, generalisation, generalized_procrustes,
                        procrustes_align, specificity, structure_correlations)

MODELS = [{"method": "pca", "scheme": "pdm"}, {"method": "pca", "scheme": "somos"},
          {"method": "pca", "scheme": "independent"}]


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def _params(**kw):
    base = {"models": MODELS, "specificity": {"n_samples": 200, "n_modes": [1, 2]}, "cca_reg": 0.1}
    base.update(kw)
    return base


def test_report_equals_the_ssm_functions(rng):
    reg, _ = generative_registered(rng)
    rep = ssm_report(reg, _params())
    json.dumps(rep)  # JSON-able
    # the same pipeline written out with the kneefm.ssm functions
    x, slices = reg.stack()
    train = reg.split == "train"
    gpa = generalized_procrustes(x[train])
    test = []
    for y in x[~train]:
        r, t, _ = procrustes_align(y, gpa.mean)
        test.append(y @ r.T + t)
    test = np.stack(test)
    corr = structure_correlations(gpa.aligned, slices, 0.95, 0.1)
    np.testing.assert_allclose(rep["cca"]["matrix"], corr, atol=1e-12)
    for scheme in ("pdm", "somos", "independent"):
        models = build_models(gpa.aligned, slices, scheme, correlations=corr if scheme == "somos" else None)
        entry = rep["models"][f"pca_{scheme}"]
        assert set(entry["parts"]) == set(models)
        for part, model in models.items():
            names = None if part == "all" else [part]
            got = entry["parts"][part]
            assert got["n_modes"] == model.n_modes
            np.testing.assert_allclose(got["compactness"], compactness(model), atol=1e-12)
            gen = generalisation(model, test, align=False, structures=names)
            np.testing.assert_allclose(got["generalisation"]["mm"], gen["distance"], atol=1e-10)
            ms = sorted({1, 2, model.n_modes} & set(range(1, model.n_modes + 1)))
            spec = specificity(model, gpa.aligned, n_modes=ms, n_samples=200, rng=0, structures=names)
            assert got["specificity"]["n_modes"] == ms
            np.testing.assert_allclose(got["specificity"]["mm"], spec["specificity"], atol=1e-10)
            # exact fit (reg_weight 0) = the generalisation at the kept number of modes
            assert got["fit"]["generalisation_mm"] == pytest.approx(gen["distance"][-1], abs=1e-9)
        if scheme == "pdm":
            assert entry["fit"]["generalisation_mm"] == pytest.approx(entry["generalisation"]["mm"][-1], abs=1e-9)
    # scheme level of a per-structure scheme = vertex-weighted pooling of the parts
    ind = rep["models"]["pca_independent"]
    n = rep["n_vertices"]
    pooled = sum(n[s] * ind["parts"][s]["fit"]["generalisation_mm"] for s in n) / sum(n.values())
    assert ind["fit"]["generalisation_mm"] == pytest.approx(pooled, rel=1e-12)
    for s in n:
        assert ind["fit"]["per_structure_mm"][s] == pytest.approx(ind["parts"][s]["fit"]["generalisation_mm"])


def test_per_structure_parts_with_different_mode_counts_combine_by_vertex_count(rng):
    """FB varies along 1 mode, FC along 4: scheme curves take each part at min(m, c_part)."""
    from kneefm.ssm import RegisteredSet

    a, _ = generative_registered(rng, n_per_structure=(15, 15), sds=(5.0,), max_angle=0.0)
    b, _ = generative_registered(rng, n_per_structure=(15, 15), sds=(5.0, 3.0, 1.5, 1.0), max_angle=0.0)
    centred = {"FB": a.points["FB"] - a.points["FB"].mean(1, keepdims=True),
               "FC": b.points["FC"] - b.points["FC"].mean(1, keepdims=True)}
    reg = RegisteredSet.from_arrays(a.subject_ids, a.split, a.template_id, centred,
                                    {"FB": a.faces["FB"], "FC": b.faces["FC"]})
    rep = ssm_report(reg, _params(models=[{"method": "pca", "scheme": "independent"}],
                                  specificity={"n_samples": 50, "n_modes": [1, 2]}))
    m = rep["models"]["pca_independent"]
    fb, fc = m["parts"]["FB"], m["parts"]["FC"]
    assert (fb["n_modes"], fc["n_modes"]) == (1, 4) and m["n_modes"] == 5
    assert m["specificity"]["n_modes"] == [1, 2, 4]
    spec = {p: dict(zip(e["specificity"]["n_modes"], e["specificity"]["mm"])) for p, e in m["parts"].items()}
    for k, mm in enumerate(m["specificity"]["n_modes"]):
        assert m["specificity"]["mm"][k] == pytest.approx((15 * spec["FB"][1] + 15 * spec["FC"][min(mm, 4)]) / 30)
    for k, mm in enumerate(m["generalisation"]["n_modes"]):
        assert m["generalisation"]["mm"][k] == pytest.approx(
            (fb["generalisation"]["mm"][0] + fc["generalisation"]["mm"][min(mm, 4) - 1]) / 2)


def test_known_generative_model_is_recovered(rng):
    reg, truth = generative_registered(rng, n_subjects=40, n_test=8)
    an = analyse(reg, _params(models=[{"method": "pca", "scheme": "pdm"}]))
    part = an.report["models"]["pca_pdm"]["parts"]["all"]
    # variances 25, 9, 2.25: 98 % needs all three modes, and they explain (almost) everything
    assert part["n_modes"] == 3
    assert part["compactness"][-1] > 0.999
    # eigenvalues = those of the sample covariance of the training coefficients (Q is orthonormal)
    ev = np.linalg.eigvalsh(np.cov(truth["b"][:32].T))[::-1]
    np.testing.assert_allclose(part["eigenvalues"], ev, rtol=0.01)
    # and the modes span the true ones
    modes = an.models["pca_pdm"]["all"].modes
    np.testing.assert_allclose(np.linalg.svd(modes.T @ truth["modes"], compute_uv=False), 1.0, atol=1e-3)
    g = part["generalisation"]["mm"]
    assert g[0] > g[1] > g[2] and g[2] < 0.05 * g[0]   # residual only from the alignment
    # test transforms invert exactly: aligned -> world gives the registered points back
    x, _ = reg.stack()
    for k, sid in enumerate(an.test_ids):
        r, t, s = an.transforms[sid]
        np.testing.assert_allclose(to_world(an.aligned_test[k], r, t, s), x[list(reg.subject_ids).index(sid)],
                                   atol=1e-9)


def test_regularised_fit_shrinks_to_the_mean(rng):
    reg, _ = generative_registered(rng)
    exact = ssm_report(reg, _params(models=[{"method": "pca", "scheme": "pdm"}]))
    strong = ssm_report(reg, _params(models=[{"method": "pca", "scheme": "pdm"}], fit={"reg_weight": 1e8}))
    mild = ssm_report(reg, _params(models=[{"method": "pca", "scheme": "pdm"}], fit={"reg_weight": 1.0}))
    e, s, m = (r["models"]["pca_pdm"] for r in (exact, strong, mild))
    # w -> infinity: b -> 0, the reconstruction is the mean (distance of the test shapes to the mean)
    an = analyse(reg, _params(models=[{"method": "pca", "scheme": "pdm"}]))
    to_mean = np.linalg.norm(an.aligned_test - an.models["pca_pdm"]["all"].mean.reshape(-1, 3), axis=-1).mean()
    assert s["fit"]["generalisation_mm"] == pytest.approx(to_mean, rel=1e-4)
    assert e["fit"]["generalisation_mm"] < m["fit"]["generalisation_mm"] < s["fit"]["generalisation_mm"]
    # the same for the paper's printed form at a tiny weight: it stays close to the exact fit
    paper = ssm_report(reg, _params(models=[{"method": "pca", "scheme": "pdm"}],
                                    fit={"reg_weight": 1e-10, "form": "paper"}))
    assert paper["models"]["pca_pdm"]["fit"]["generalisation_mm"] == pytest.approx(
        e["fit"]["generalisation_mm"], rel=1e-3)
    # the fit matches fit_shape on the aligned test shapes
    model = an.models["pca_pdm"]["all"]
    d = [np.linalg.norm(fit_shape(model, y, reg_weight=1.0).points - y, axis=1).mean() for y in an.aligned_test]
    assert m["fit"]["generalisation_mm"] == pytest.approx(np.mean(d), rel=1e-9)


def test_dice_of_an_exact_reconstruction_equals_the_direct_voxelisation(rng, sphere_mesh):
    reg, dataset = sphere_registered(rng, sphere_mesh)
    rep = ssm_report(reg, _params(models=[{"method": "pca", "scheme": "pdm"}], specificity={"n_samples": 0}),
                     dataset=dataset)
    m = rep["models"]["pca_pdm"]
    assert m["parts"]["all"]["n_modes"] == 2               # two independent radii
    assert m["fit"]["generalisation_mm"] < 1e-9            # exactly reconstructed
    d = m["fit"]["dice"]
    assert d["n_subjects"] == 3 and set(d["per_subject"]) == set(rep["test_ids"])
    x = {s: reg.points[s] for s in reg.structures}
    for sid, per in d["per_subject"].items():
        lm = dataset.read(sid)
        k = list(reg.subject_ids).index(sid)
        for s in ("FB", "FC"):
            direct = dice(voxelize_mesh(x[s][k], reg.faces[s], lm.labels.shape, lm.affine),
                          dataset.structure_mask(lm, s))
            assert per[s] == pytest.approx(direct, abs=1e-12)
            assert per[s] > 0.85                           # a finely tessellated sphere vs the analytic ball
    # a limit on the subjects, and Dice off
    dataset.reads.clear()
    lim = ssm_report(reg, _params(models=[{"method": "pca", "scheme": "pdm"}], specificity={"n_samples": 0},
                                  dice_max_subjects=1), dataset=dataset)
    assert lim["models"]["pca_pdm"]["fit"]["dice"]["n_subjects"] == 1 and len(dataset.reads) == 1
    off = ssm_report(reg, _params(models=[{"method": "pca", "scheme": "pdm"}], dice=False), dataset=dataset)
    assert "dice" not in off["models"]["pca_pdm"]["fit"]


def test_rpca_and_single_structure_and_no_test_subjects(rng):
    reg, _ = generative_registered(rng)
    rep = ssm_report(reg, _params(models=[{"method": "rpca", "scheme": "pdm"}, {"method": "rpca", "scheme": "somos"}]))
    assert rep["models"]["rpca_pdm"]["method"] == "rpca"
    assert rep["models"]["rpca_pdm"]["fit"]["generalisation_mm"] < 1.0
    one = ssm_report(reg.select(structures=["FC"]), _params())
    assert list(one["models"]) == ["pca_pdm"] and one["cca"] is None   # every scheme is the PDM
    train_only = reg.select("train")
    rep = ssm_report(train_only, _params())
    assert rep["n_test"] == 0 and "fit" not in rep["models"]["pca_pdm"]
    assert "specificity" in rep["models"]["pca_pdm"]
    assert set(key_metrics(rep)) >= {"pca_pdm/n_modes", "pca_pdm/specificity_mm"}


def test_bad_parameters_and_inputs_give_clear_errors(rng):
    reg, _ = generative_registered(rng, n_subjects=8, n_test=7)
    with pytest.raises(KneeFMError, match="at least 2 training"):
        ssm_report(reg, _params())
    for bad, msg in (({"fit": {"reg_wieght": 1}}, "unknown ssm.fit"), ({"variance": 1.5}, "variance"),
                     ({"models": [{"method": "ica", "scheme": "pdm"}]}, "unknown method"),
                     ({"models": [{"method": "pca", "scheme": "pdm"}] * 2}, "twice"),
                     ({"fit": {"form": "exact"}}, "form"), ({"colour": 1}, "unknown ssm config")):
        with pytest.raises(KneeFMError, match=msg):
            SSMParams.from_config(bad)


def test_default_config_file_parses():
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(OmegaConf.load(Path(__file__).parents[2] / "conf" / "ssm" / "default.yaml"))
    p = SSMParams.from_config(cfg)
    assert p.variance == 0.98 and p.cca_variance == 0.95 and p.fit_reg_weight == 0.0 and p.fit_form == "map"
    assert p.specificity_n_samples == 500 and p.specificity_distribution == "uniform" and p.dice
    assert [m.key for m in p.models] == ["pca_pdm", "pca_somos"]


def test_cropped_reconstruction_dice_equals_whole_grid_dice(rng, sphere_mesh):
    """Dice on the box of reconstruction + ground truth = Dice on the whole grid, for a
    reconstruction that is shifted (partly off the grid, overlapping the other structure), one
    entirely off the grid, and with the ground truth read once (TruthMasks) or not."""
    from kneefm.analysis.reconstruction_dice import TruthMasks, reconstruction_dice
    from kneefm.evaluation import voxelize_structures

    reg, dataset = sphere_registered(rng, sphere_mesh)
    sid = reg.subject_ids[-1]
    k = list(reg.subject_ids).index(sid)
    lm = dataset.read(sid)
    r, t = np.linalg.qr(rng.normal(size=(3, 3)))[0], rng.normal(size=3)
    r *= np.sign(np.linalg.det(r))
    truth = TruthMasks.read(lm, dataset, ["FB", "FC"])
    for shift in ({"FB": [0.0, 0, 0], "FC": [0.0, 0, 0]}, {"FB": [-14.0, 3, 0], "FC": [-9.0, 0, 2]},
                  {"FB": [0.0, 0, 0], "FC": [400.0, 0, 0]}):
        world = {s: reg.points[s][k] + shift[s] for s in ("FB", "FC")}
        aligned = {s: world[s] @ r.T + t for s in world}                     # aligned = X R^T + t
        full = voxelize_structures({s: (world[s], reg.faces[s]) for s in world}, lm.labels.shape, lm.affine,
                                   {"FB": 1, "FC": 2})
        want = {s: dice(full == v, dataset.structure_mask(lm, s)) for s, v in (("FB", 1), ("FC", 2))}
        for got in (reconstruction_dice(aligned, reg.faces, r, t, 1.0, lm, dataset),
                    reconstruction_dice(aligned, reg.faces, r, t, 1.0, lm, dataset, truth)):
            assert got == pytest.approx(want, abs=1e-12)
    assert want["FC"] == 0.0 and 0.5 < want["FB"] < 1.0                     # the last case: FC off the grid


def test_dice_of_a_cut_surface_counts_only_this_side_of_the_cut(rng, sphere_mesh):
    """A ball's surface cut open by a plane (as a bone cut to the images' common field of view),
    against the whole ball's mask: Dice on the kept side of the cut is that of the whole ball's
    reconstruction; the cut-off part of the mask is not counted against it."""
    from kneefm.analysis.reconstruction_dice import reconstruction_dice
    from kneefm.geometry.field_of_view import Halfspaces, cut_surface

    _, dataset = sphere_registered(rng, sphere_mesh)
    sid = next(iter(dataset.centres))
    lm = dataset.read(sid)
    unit, faces = sphere_mesh
    whole = unit * dataset.radii[sid]["FB"] + dataset.centres[sid]["FB"]
    top = dataset.centres[sid]["FB"][2] + 0.4 * dataset.radii[sid]["FB"]
    verts, cut_faces, _ = cut_surface(whole, faces, Halfspaces([[0.0, 0.0, 1.0]], [top]))
    identity = (np.eye(3), np.zeros(3), 1.0)
    whole_dice = reconstruction_dice({"FB": whole}, {"FB": faces}, *identity, lm, dataset)["FB"]
    cut_dice = reconstruction_dice({"FB": verts}, {"FB": cut_faces}, *identity, lm, dataset)["FB"]
    truth = dataset.structure_mask(lm, "FB")
    naive = dice(voxelize_mesh(verts, cut_faces, lm.labels.shape, lm.affine), truth)
    assert whole_dice > 0.85 and naive < whole_dice - 0.05
    assert cut_dice == pytest.approx(whole_dice, abs=0.03)
