"""compute_descriptor: registry, combinations, parameter routing, disk cache, bad input."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from kneefm.descriptors import DESCRIPTORS, compute_descriptor, register_descriptor, shot, xyz
from kneefm.geometry.shape import Shape


@pytest.fixture
def counted(monkeypatch):
    """Replace registered descriptors by wrappers that count their calls."""
    calls: dict[str, int] = {}

    def install(name: str) -> dict[str, int]:
        original = DESCRIPTORS[name]

        @functools.wraps(original)
        def wrapper(*args, **kwargs):
            calls[name] = calls.get(name, 0) + 1
            return original(*args, **kwargs)

        monkeypatch.setitem(DESCRIPTORS, name, wrapper)
        return calls

    return install


def test_registry_names_and_widths(bumpy_shape):
    assert {"shot", "fpfh", "hks", "wks", "xyz"} <= set(DESCRIPTORS)
    widths = {"shot": 352, "fpfh": 33, "hks": 16, "wks": 100, "xyz": 3}
    for name, d in widths.items():
        out = compute_descriptor(name, bumpy_shape)
        assert out.shape == (bumpy_shape.n_verts, d) and out.dtype == np.float32, name


def test_combination_concatenates_and_routes_params(bumpy_shape):
    combo = compute_descriptor("shot+HKS", bumpy_shape, radius_rel=0.1, hks={"n_times": 8})
    assert combo.shape == (bumpy_shape.n_verts, 352 + 8)
    np.testing.assert_array_equal(combo[:, :352], shot(bumpy_shape, radius_rel=0.1))
    np.testing.assert_array_equal(combo[:, 352:], compute_descriptor("hks", bumpy_shape, n_times=8))


def test_xyz_is_centred(bumpy_shape):
    shifted = Shape(verts=bumpy_shape.verts + [100.0, -50.0, 7.0], faces=bumpy_shape.faces,
                    normals=bumpy_shape.normals, vertex_areas=bumpy_shape.vertex_areas,
                    evals=bumpy_shape.evals, evecs=bumpy_shape.evecs)
    a, b = xyz(bumpy_shape), xyz(shifted)
    np.testing.assert_allclose(a, b, atol=1e-4)
    np.testing.assert_allclose(bumpy_shape.vertex_areas @ a.astype(np.float64), 0.0, atol=1e-2)


def test_second_call_hits_the_cache(bumpy_shape, tmp_path, counted):
    calls = counted("shot")
    first = compute_descriptor("shot", bumpy_shape, cache_dir=tmp_path, radius_rel=0.08)
    second = compute_descriptor("shot", bumpy_shape, cache_dir=tmp_path, radius_rel=0.08)
    assert calls["shot"] == 1
    np.testing.assert_array_equal(first, second)
    files = list(tmp_path.glob("desc_shot_*.npz"))
    assert len(files) == 1
    compute_descriptor("shot", bumpy_shape, cache_dir=tmp_path, radius_rel=0.09)
    assert calls["shot"] == 2 and len(list(tmp_path.glob("desc_shot_*.npz"))) == 2
    # a combination reuses the cached component
    compute_descriptor("shot+xyz", bumpy_shape, cache_dir=tmp_path, radius_rel=0.08)
    assert calls["shot"] == 2


def test_spectral_cache_key_includes_the_spectrum(bumpy_shape, tmp_path, counted):
    calls = counted("hks")
    compute_descriptor("hks", bumpy_shape, cache_dir=tmp_path)
    fewer = Shape(verts=bumpy_shape.verts, faces=bumpy_shape.faces, normals=bumpy_shape.normals,
                  vertex_areas=bumpy_shape.vertex_areas, evals=bumpy_shape.evals[:20],
                  evecs=bumpy_shape.evecs[:, :20])
    compute_descriptor("hks", fewer, cache_dir=tmp_path)
    assert calls["hks"] == 2


@pytest.mark.parametrize("damage", ["garbage", "wrong_rows"])
def test_corrupt_cache_file_is_recomputed(bumpy_shape, tmp_path, counted, damage):
    calls = counted("shot")
    good = compute_descriptor("shot", bumpy_shape, cache_dir=tmp_path)
    (path,) = tmp_path.glob("desc_shot_*.npz")
    if damage == "garbage":
        path.write_bytes(b"PK\x03\x04 this is not a zip file")
    else:
        np.savez(path, desc=np.zeros((3, 352), dtype=np.float32))
    again = compute_descriptor("shot", bumpy_shape, cache_dir=tmp_path)
    assert calls["shot"] == 2
    np.testing.assert_array_equal(again, good)
    third = compute_descriptor("shot", bumpy_shape, cache_dir=tmp_path)
    assert calls["shot"] == 2
    np.testing.assert_array_equal(third, good)


def test_unknown_name_lists_known_names(bumpy_shape):
    with pytest.raises(ValueError, match="unknown descriptor 'sift'.*fpfh, hks, shot, wks, xyz"):
        compute_descriptor("shot+sift", bumpy_shape)
    with pytest.raises(ValueError, match="names a component twice"):
        compute_descriptor("hks+hks", bumpy_shape)


def test_unknown_parameter_is_refused(bumpy_shape):
    with pytest.raises(ValueError, match="no descriptor among .* has a parameter 'radius_mm'"):
        compute_descriptor("shot", bumpy_shape, radius_mm=3.0)
    with pytest.raises(ValueError, match="'hks' has no parameter 'radius'"):
        compute_descriptor("shot+hks", bumpy_shape, hks={"radius": 3.0})


def test_register_a_new_descriptor(bumpy_shape, monkeypatch):
    monkeypatch.setattr("kneefm.descriptors.registry.DESCRIPTORS", dict(DESCRIPTORS))
    from kneefm.descriptors import registry

    @register_descriptor("ones")
    def ones(shape, width: int = 2):
        return np.ones((shape.n_verts, width))

    assert registry.DESCRIPTORS["ones"] is ones
    out = registry.compute_descriptor("ones+xyz", bumpy_shape, width=4)
    assert out.shape == (bumpy_shape.n_verts, 7) and out.dtype == np.float32
    with pytest.raises(ValueError, match="lower case"):
        register_descriptor("Bad+Name")


@pytest.mark.parametrize("name", ["shot", "fpfh"])
def test_radius_too_small_is_a_clear_error(bumpy_shape, name):
    with pytest.raises(ValueError, match=rf"{name.upper()}: \d+ of 2562 vertices .* radius is too small"):
        compute_descriptor(name, bumpy_shape, radius=0.5)
    with pytest.raises(ValueError, match="radius_rel must be a positive number"):
        compute_descriptor(name, bumpy_shape, radius_rel=-0.1)
