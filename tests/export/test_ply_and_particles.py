"""PLY meshes (with Slicer's SPACE=RAS comment) and ShapeWorks particle files and project."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kneefm.errors import KneeFMError
from kneefm.export.ply import read_ply, read_ply_colours, write_ply
from kneefm.export.shapeworks import particles_name, read_particles, write_particles, write_shapeworks
from tests.helpers.meshes import icosphere


def test_ply_round_trip_and_header(tmp_path):
    verts, faces = icosphere(2, radius=30.0)
    verts = verts + np.array([100.0, -50.0, 20.0])
    path = write_ply(tmp_path / "sub" / "m.ply", verts, faces)
    v, f = read_ply(path)
    np.testing.assert_array_equal(v, verts)            # doubles in the file: exact
    np.testing.assert_array_equal(f, faces)
    header = path.read_bytes().split(b"end_header\n")[0].split(b"\n")
    assert header[:3] == [b"ply", b"format binary_little_endian 1.0", b"comment SPACE=RAS"]
    assert f"element vertex {len(verts)}".encode() in header and f"element face {len(faces)}".encode() in header
    assert not list(tmp_path.glob("sub/.*"))          # no temporary file left behind


def test_ply_vertex_colours_round_trip_to_one_part_in_255(tmp_path):
    verts, faces = icosphere(1, radius=10.0)
    colours = np.random.default_rng(0).uniform(size=verts.shape)
    path = write_ply(tmp_path / "c.ply", verts, faces, colours)
    header = path.read_bytes().split(b"end_header\n")[0]
    assert b"property uchar red" in header and b"comment SPACE=RAS" in header
    back = read_ply_colours(path)
    assert np.abs(back - colours).max() <= 0.5 / 255 + 1e-9        # stored as round(255 c)
    assert read_ply_colours(write_ply(tmp_path / "plain.ply", verts, faces)) is None
    with pytest.raises(KneeFMError, match="colours"):
        write_ply(tmp_path / "bad.ply", verts, faces, colours * 2.0)


def test_ply_rejects_bad_meshes(tmp_path):
    with pytest.raises(KneeFMError, match="outside"):
        write_ply(tmp_path / "m.ply", np.zeros((3, 3)), np.array([[0, 1, 3]]))
    with pytest.raises(KneeFMError, match=r"\(n, 3\)"):
        write_ply(tmp_path / "m.ply", np.zeros((3, 2)), np.array([[0, 1, 2]]))
    with pytest.raises(KneeFMError, match="not found"):
        read_ply(tmp_path / "missing.ply")


def test_particles_one_xyz_line_per_point(tmp_path, rng):
    points = rng.normal(scale=40.0, size=(7, 3))
    path = write_particles(tmp_path / particles_name("k01", "FB", "local"), points)
    assert path.name == "k01_FB_local.particles"
    lines = path.read_text().splitlines()
    assert len(lines) == 7 and all(len(line.split(" ")) == 3 for line in lines)
    np.testing.assert_allclose([float(x) for x in lines[2].split()], points[2], rtol=1e-8)
    np.testing.assert_allclose(read_particles(path), points, rtol=1e-8)
    with pytest.raises(KneeFMError, match="local' or 'world"):
        particles_name("k01", "FB", "global")


def test_shapeworks_project_lists_every_subject_and_domain(tmp_path, rng):
    ids = ["a", "b"]
    local = {"FB": rng.normal(size=(2, 5, 3)), "FC": rng.normal(size=(2, 4, 3))}
    world = {s: p + 1.0 for s, p in local.items()}
    meshes = {(i, s): tmp_path / "meshes" / f"{i}_{s}.ply" for i in ids for s in local}
    written = write_shapeworks(tmp_path / "sw", ids, local, world, meshes)
    assert len(written) == 2 * 2 * 2 + 1
    project = json.loads((tmp_path / "sw" / "project.swproj").read_text())
    assert [row["name"] for row in project["data"]] == ids
    row = project["data"][1]
    assert row["shape_FC"] == row["groomed_FC"] == "../meshes/b_FC.ply"
    assert row["local_particles_FB"] == "b_FB_local.particles" and row["world_particles_FC"] == "b_FC_world.particles"
    assert all(isinstance(v, str) for r in project["data"] for v in r.values())   # ShapeWorks reads string maps
    np.testing.assert_allclose(read_particles(tmp_path / "sw" / "b_FC_world.particles"), world["FC"][1], rtol=1e-8)
    np.testing.assert_allclose(read_particles(tmp_path / "sw" / "a_FB_local.particles"), local["FB"][0], rtol=1e-8)
