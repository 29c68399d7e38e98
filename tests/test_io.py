"""Mesh files: the fast reader of perfcap's own PLY layout against trimesh, its errors,
and the fallback for any other file; NPZ files as numpy reads them."""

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


@pytest.mark.parametrize("compress", [True, False])
def test_npz_round_trip_is_numpys_format_and_reproducible(tmp_path, compress):
    """Arrays of every kind read back by numpy unchanged; the same arrays give the same
    bytes; compressed files are deflated and smaller than stored ones."""
    import zipfile

    from perfcap.io import load_npz, save_npz

    rng = np.random.default_rng(0)
    arrays = {
        "points": rng.normal(size=(5000, 3)).astype(np.float32),
        "part": rng.integers(0, 10, 5000),
        "keep": rng.random(5000) > 0.5,
        "method": np.array("huang2013"),
        "empty": np.zeros((0, 3)),
    }
    first, second = tmp_path / "a.npz", tmp_path / "b.npz"
    save_npz(first, arrays, compress=compress)
    save_npz(second, arrays, compress=compress)
    assert first.read_bytes() == second.read_bytes()
    with np.load(first, allow_pickle=False) as data:
        assert sorted(data.files) == sorted(arrays)
        for key, value in arrays.items():
            assert data[key].dtype == value.dtype and data[key].shape == value.shape
            np.testing.assert_array_equal(data[key], value)
    assert load_npz(first, required=("points",))["part"].tolist() == arrays["part"].tolist()
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    assert {e.compress_type for e in zipfile.ZipFile(first).infolist()} == {method}
    if compress:
        save_npz(tmp_path / "stored.npz", arrays, compress=False)
        assert first.stat().st_size < 0.8 * (tmp_path / "stored.npz").stat().st_size


def test_atomic_output_clears_a_killed_writers_temporary(tmp_path):
    """A writer killed mid-file leaves ``.<name>.<random><suffix>``; writing that file again
    removes it, and leaves other files' temporaries alone."""
    from perfcap.io import atomic_output

    target = tmp_path / "000001.ply"
    stale = tmp_path / ".000001.ply.k3j2x9q1.ply"
    other = tmp_path / ".000002.ply.a8d7f6e5.ply"
    stale.write_bytes(b"ply\nformat binary_little_endian 1.0\n")
    other.write_bytes(b"ply\n")
    with atomic_output(target) as tmp:
        assert tmp.name.startswith(".000001.ply.") and tmp.suffix == ".ply"
        assert not stale.exists()
        tmp.write_bytes(b"whole")
    assert target.read_bytes() == b"whole"
    assert sorted(p.name for p in tmp_path.iterdir()) == [other.name, target.name]
    with pytest.raises(RuntimeError), atomic_output(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError
    assert target.read_bytes() == b"whole"
    assert sorted(p.name for p in tmp_path.iterdir()) == [other.name, target.name]
