"""Mesh files: the fast reader of perfcap's own PLY layout against trimesh, its errors,
and the fallback for any other file."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from perfcap.errors import InputError
from perfcap.io import read_mesh, read_mesh_comments, write_mesh


@pytest.fixture()
def mesh():
    return trimesh.creation.icosphere(subdivisions=2, radius=0.5)


@pytest.mark.parametrize("with_normals", [False, True])
def test_own_ply_round_trip_matches_trimesh(tmp_path, mesh, with_normals):
    path = tmp_path / "m.ply"
    normals = mesh.vertex_normals if with_normals else None
    write_mesh(path, mesh.vertices, mesh.faces, normals, comments=["perfcap_test {}"])
    vertices, faces, read_normals = read_mesh(path)
    loaded = trimesh.load(path, process=False, force="mesh")
    np.testing.assert_array_equal(vertices, np.asarray(loaded.vertices))
    np.testing.assert_array_equal(faces, np.asarray(loaded.faces))
    np.testing.assert_allclose(vertices, mesh.vertices, atol=1e-6)
    if with_normals:
        np.testing.assert_allclose(read_normals, mesh.vertex_normals, atol=1e-6)
    else:
        assert read_normals is None
    assert read_mesh_comments(path) == ["perfcap_test {}"]


def test_other_ply_layouts_are_read_by_trimesh(tmp_path, mesh):
    path = tmp_path / "ascii.ply"
    mesh.export(path, encoding="ascii")
    vertices, faces, _ = read_mesh(path)
    np.testing.assert_allclose(vertices, mesh.vertices, atol=1e-6)
    np.testing.assert_array_equal(faces, mesh.faces)


def test_truncated_and_corrupt_ply_are_named(tmp_path, mesh):
    path = tmp_path / "cut.ply"
    write_mesh(path, mesh.vertices, mesh.faces)
    data = path.read_bytes()
    path.write_bytes(data[:-7])
    with pytest.raises(InputError, match=rf"^{path}: truncated or padded PLY"):
        read_mesh(path)
    bad = tmp_path / "bad.ply"
    faces = mesh.faces.copy()
    faces[0, 0] = len(mesh.vertices) + 5
    write_mesh(bad, mesh.vertices, faces)
    with pytest.raises(InputError, match=rf"^{bad}: mesh faces index missing vertices$"):
        read_mesh(bad)
    nan = tmp_path / "nan.ply"
    vertices = mesh.vertices.copy()
    vertices[3] = np.nan
    write_mesh(nan, vertices, mesh.faces)
    with pytest.raises(InputError, match=rf"^{nan}: mesh has non-finite vertex coordinates$"):
        read_mesh(nan)
    with pytest.raises(InputError, match=r"missing.ply: file not found$"):
        read_mesh(tmp_path / "missing.ply")
