"""Tests of the exports: BVH (through an independent parser), joints CSV and the glTF sequence.

The BVH is read back with the ``bvh`` package from PyPI, which parses the hierarchy and
channel values but does no kinematics; the forward kinematics below is written from the
BVH conventions (channels compose in file order, child = parent + parent_rotation @
OFFSET) and shares nothing with :mod:`perfcap.export` or :mod:`perfcap.motion`. The GLB is
parsed here with ``struct`` and ``json`` by the glTF 2.0 specification, and its base
mesh is also loaded with trimesh's glTF reader.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import bvh  # the independent reader from PyPI (test extras)
import numpy as np
import pandas as pd
import pytest
import trimesh
from conftest import random_rotation
from scipy.spatial.transform import Rotation

from perfcap.body import forward_kinematics, load_body
from perfcap.errors import InputError
from perfcap.export import (
    export_fits,
    joint_rotations,
    joints_csv_columns,
    sequence_skeleton,
    skeleton_error,
    up_rotation,
    write_bvh,
    write_joints_csv,
    write_mesh_sequence,
)
from perfcap.fit import save_fit
from perfcap.skeleton import CHILDREN, JOINT_NAMES, LEAVES, N_JOINTS, PARENTS

J = {name: i for i, name in enumerate(JOINT_NAMES)}
FPS = 25.0
MM = 1e-3


# --------------------------------------------------------------------------------------
# Independent BVH forward kinematics
# --------------------------------------------------------------------------------------


def _elementary(axis: str, degrees: np.ndarray) -> np.ndarray:
    """Right-handed rotation matrices about a coordinate axis, (F,) degrees -> (F, 3, 3)."""
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    rows = {
        "x": [[one, zero, zero], [zero, c, -s], [zero, s, c]],
        "y": [[c, zero, s], [zero, one, zero], [-s, zero, c]],
        "z": [[c, -s, zero], [s, c, zero], [zero, zero, one]],
    }[axis]
    return np.moveaxis(np.array(rows, dtype=np.float64), (0, 1), (-2, -1))


def read_bvh_positions(path: Path) -> tuple[dict[str, np.ndarray], object]:
    """Joint positions (F, 3) by name, in the file's axes and units, and the parsed file."""
    mocap = bvh.Bvh(path.read_text())
    n_frames = mocap.nframes
    pos: dict[str, np.ndarray] = {}
    rot: dict[str, np.ndarray] = {}
    for name in mocap.get_joints_names():  # depth first: parents come before children
        offset = np.array(mocap.joint_offset(name))
        channels = mocap.joint_channels(name)
        values = np.array(mocap.frames_joint_channels(name, channels), dtype=np.float64)
        values = values.reshape(n_frames, len(channels))
        r = np.broadcast_to(np.eye(3), (n_frames, 3, 3)).copy()
        t = np.zeros((n_frames, 3))
        for k, channel in enumerate(channels):
            axis, kind = channel[0].lower(), channel[1:]
            if kind == "rotation":
                r = r @ _elementary(axis, values[:, k])
            else:
                t[:, "xyz".index(axis)] = values[:, k]
        parent = mocap.joint_parent(name)
        if parent is None:
            pos[name] = offset + t
            rot[name] = r
        else:
            pos[name] = pos[parent.name] + rot[parent.name] @ offset
            rot[name] = rot[parent.name] @ r
    return pos, mocap


def reimported_joints(path: Path, up: str, scale: float = 1.0) -> np.ndarray:
    """Re-imported joints (F, 15, 3) in metres and the dataset's world axes."""
    pos, _ = read_bvh_positions(path)
    file_axes = np.stack([pos[name] for name in JOINT_NAMES], axis=1) / scale
    return file_axes @ up_rotation(up)  # row vectors: C^T x = x @ C


# --------------------------------------------------------------------------------------
# Motions with rest bone lengths (forward kinematics) and with varying ones
# --------------------------------------------------------------------------------------


def world_from_z_up(up: str) -> np.ndarray:
    """Rotation taking the built-in body's +Z-up world to a world with the given up."""
    return up_rotation(up).T @ up_rotation("+z")


def random_motion(rest: np.ndarray, n_frames: int, seed: int = 0) -> np.ndarray:
    """Joints (F, 15, 3) posed by forward kinematics: rest bone lengths, random rotations.

    Frame 0 is the rest pose, frame 1 puts joints exactly at the ZXY Euler singularity
    (90 degrees about the lateral axis), the rest are random (half of them uniform).
    """
    rng = np.random.default_rng(seed)
    local = np.empty((n_frames, N_JOINTS, 3, 3))
    for f in range(n_frames):
        for j in range(N_JOINTS):
            if f == 0:
                local[f, j] = np.eye(3)
            elif f % 2:
                local[f, j] = Rotation.from_rotvec(rng.normal(scale=0.7, size=3)).as_matrix()
            else:
                local[f, j] = random_rotation(rng)
    if n_frames > 1:
        # The body's lateral axis is world X: 90 degrees about it is the ZXY singularity.
        hinge = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
        local[1] = np.eye(3)
        local[1, J["pelvis"]] = hinge
        local[1, J["hip_l"]] = hinge
        local[1, J["knee_r"]] = hinge.T
    root = rng.normal(scale=0.5, size=(n_frames, 3))
    root[0] = 0.0
    joints, _ = forward_kinematics(rest, local, root)
    return joints


def stretch_bones(joints: np.ndarray, seed: int = 1, spread: float = 0.05) -> np.ndarray:
    """Joints whose bones are scaled by random factors in [1 - spread, 1 + spread]."""
    rng = np.random.default_rng(seed)
    out = joints.copy()
    for j in range(1, N_JOINTS):
        p = PARENTS[j]
        s = rng.uniform(1 - spread, 1 + spread, size=(len(joints), 1))
        out[:, j] = out[:, p] + s * (joints[:, j] - joints[:, p])
    return out


@pytest.fixture(scope="module")
def body_rest() -> np.ndarray:
    return load_body("average").joints


# --------------------------------------------------------------------------------------
# BVH
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("up", ["+z", "+y", "-x"])
def test_up_rotation_is_proper_and_maps_up_to_y(up: str) -> None:
    c = up_rotation(up)
    np.testing.assert_allclose(c @ c.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(c) == pytest.approx(1.0)
    up_vec = np.eye(3)["xyz".index(up[1])] * (1 if up[0] == "+" else -1)
    np.testing.assert_allclose(c @ up_vec, [0, 1, 0])


def test_documented_axis_mappings() -> None:
    p = np.array([0.1, 0.2, 0.3])
    np.testing.assert_allclose(up_rotation("+z") @ p, [0.1, 0.3, -0.2])  # (x, z, -y)
    np.testing.assert_allclose(up_rotation("+y") @ p, p)
    np.testing.assert_allclose(up_rotation("+x") @ p, [0.2, 0.1, -0.3])  # (y, x, -z)


def test_joint_rotations_reproduce_forward_kinematics(body_rest: np.ndarray) -> None:
    joints = random_motion(body_rest, 12)
    local = joint_rotations(joints, body_rest)
    assert local.shape == (12, N_JOINTS, 3, 3)
    eye = np.broadcast_to(np.eye(3), local.shape)
    np.testing.assert_allclose(local @ np.swapaxes(local, -1, -2), eye, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(local), 1.0, atol=1e-12)
    for leaf in LEAVES:
        np.testing.assert_allclose(local[:, leaf], eye[:, leaf], atol=1e-12)
    posed, _ = forward_kinematics(body_rest, local, joints[:, 0] - body_rest[0])
    np.testing.assert_allclose(posed, joints, atol=1e-9)
    assert skeleton_error(joints, body_rest).max() < 1e-9


@pytest.mark.filterwarnings("error")  # the gimbal-lock frame must not warn
@pytest.mark.parametrize("up", ["+z", "+y"])
def test_bvh_round_trip_within_1mm(tmp_path: Path, body_rest: np.ndarray, up: str) -> None:
    to_world = world_from_z_up(up)
    rest = body_rest @ to_world.T
    joints = random_motion(body_rest, 40) @ to_world.T
    path = tmp_path / "skeleton.bvh"
    write_bvh(path, joints, rest, FPS, up=up)

    back = reimported_joints(path, up)
    err = np.linalg.norm(back - joints, axis=-1)
    assert err.max() < 1 * MM
    assert err.max() < 5e-6  # measured 2e-6: the file's 1e-6 rounding along the chain

    _, mocap = read_bvh_positions(path)
    assert mocap.nframes == 40
    assert mocap.frame_time == pytest.approx(1 / FPS)
    assert mocap.get_joints_names() == ["pelvis", "neck", "head", "shoulder_l", "elbow_l",
                                        "wrist_l", "shoulder_r", "elbow_r", "wrist_r",
                                        "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r",
                                        "ankle_r"]  # fmt: skip
    assert mocap.joint_channels("pelvis") == [
        "Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"
    ]  # fmt: skip
    for name in JOINT_NAMES[1:]:
        assert mocap.joint_channels(name) == ["Zrotation", "Xrotation", "Yrotation"]
        assert mocap.joint_parent(name).name == JOINT_NAMES[PARENTS[J[name]]]
    leaves = {node.parent.name for node in mocap.search("End", "Site")}
    assert leaves == {JOINT_NAMES[j] for j in LEAVES}
    # OFFSETs are the rest bones in BVH axes; the rest pose is frame 0.
    c = up_rotation(up)
    for name in JOINT_NAMES[1:]:
        bone = rest[J[name]] - rest[PARENTS[J[name]]]
        np.testing.assert_allclose(mocap.joint_offset(name), c @ bone, atol=1e-6)


@pytest.mark.parametrize("up", ["+z", "+y"])
def test_bvh_is_y_up_and_keeps_left_and_right(
    tmp_path: Path, body_rest: np.ndarray, up: str
) -> None:
    to_world = world_from_z_up(up)
    joints = random_motion(body_rest, 6) @ to_world.T
    joints[2:] = joints[0]  # a standing subject (the rest pose) in the later frames
    path = tmp_path / "s.bvh"
    write_bvh(path, joints, body_rest @ to_world.T, FPS, up=up)
    pos, _ = read_bvh_positions(path)
    standing = slice(2, None)
    assert np.all(pos["head"][standing, 1] > pos["pelvis"][standing, 1] + 0.4)
    assert np.all(pos["neck"][standing, 1] > pos["hip_l"][standing, 1])
    # The built-in body faces -Y with its left on +X (in the +Z-up world): in BVH axes
    # its left must stay +X and it must face +Z (left x up), which a mirror would flip.
    left = pos["hip_l"][standing] - pos["hip_r"][standing]
    rise = pos["neck"][standing] - pos["pelvis"][standing]
    assert np.all(left[:, 0] > 0.1)
    assert np.all(np.cross(left, rise)[:, 2] > 0.05)
    np.testing.assert_allclose(pos["shoulder_l"], joints[:, J["shoulder_l"]] @ up_rotation(up).T,
                               atol=1e-5)  # fmt: skip


def test_bvh_error_with_varying_bone_lengths(tmp_path: Path, body_rest: np.ndarray) -> None:
    joints = stretch_bones(random_motion(body_rest, 30), spread=0.05)
    path = tmp_path / "tracked.bvh"
    write_bvh(path, joints, body_rest, FPS, up="+z")
    err = np.linalg.norm(reimported_joints(path, "+z") - joints, axis=-1)
    # The BVH keeps rest lengths: the error is the accumulated length change, which
    # skeleton_error predicts up to the file's rounding.
    np.testing.assert_allclose(err, skeleton_error(joints, body_rest), atol=1e-5)
    assert err[:, 0].max() < 1e-5  # the root is placed exactly
    assert err.mean() > 5 * MM  # +-5% on 0.1-0.5 m bones is visible, and measured


def test_sequence_skeleton_absorbs_constant_differences(
    tmp_path: Path, body_rest: np.ndarray
) -> None:
    """A tracked skeleton whose bones are 3% longer and whose pelvis sits 4 mm forward of
    the rig's, constantly: the BVH built on the sequence skeleton re-imports exactly,
    the one built on the reference rig does not."""
    tracked_rest = body_rest.copy()
    tracked_rest[1:] = body_rest[0] + 1.03 * (body_rest[1:] - body_rest[0])
    tracked_rest[0] += np.array([0.0, -0.004, 0.0])  # the pelvis joint alone moves
    joints = random_motion(tracked_rest, 25)
    fitted = sequence_skeleton(joints, body_rest)
    assert skeleton_error(joints, body_rest).max() > 4 * MM
    path = tmp_path / "sequence.bvh"
    write_bvh(path, joints, fitted, FPS, up="+z")
    err = np.linalg.norm(reimported_joints(path, "+z") - joints, axis=-1)
    assert err.max() < 1e-5
    # Bone directions stay the reference's where a joint has a single child.
    for j in [j for j in range(1, N_JOINTS) if len(CHILDREN[PARENTS[j]]) == 1]:
        a = fitted[j] - fitted[PARENTS[j]]
        b = body_rest[j] - body_rest[PARENTS[j]]
        assert np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b) > 1 - 1e-12


def test_bvh_centimetres(tmp_path: Path, body_rest: np.ndarray) -> None:
    joints = random_motion(body_rest, 4)
    path = tmp_path / "cm.bvh"
    write_bvh(path, joints, body_rest, FPS, up="+z", units="cm")
    back = reimported_joints(path, "+z", scale=100.0)
    assert np.abs(back - joints).max() < 1e-6 * 10


def test_bvh_empty_and_single_frame(tmp_path: Path, body_rest: np.ndarray) -> None:
    empty = tmp_path / "empty.bvh"
    write_bvh(empty, np.zeros((0, N_JOINTS, 3)), body_rest, FPS)
    pos, mocap = read_bvh_positions(empty)
    assert mocap.nframes == 0 and pos["head"].shape == (0, 3)

    one = tmp_path / "one.bvh"
    joints = random_motion(body_rest, 3)[2:]
    write_bvh(one, joints, body_rest, FPS)
    np.testing.assert_allclose(reimported_joints(one, "+z"), joints, atol=1e-5)


# --------------------------------------------------------------------------------------
# Joints CSV
# --------------------------------------------------------------------------------------


def test_joints_csv_columns_and_values(tmp_path: Path, body_rest: np.ndarray) -> None:
    joints = random_motion(body_rest, 5)
    frames = np.arange(10, 15)
    statuses = ["reference", "ok", "retried", "ok", "diverged"]
    path = tmp_path / "joints.csv"
    write_joints_csv(path, frames, joints, FPS, statuses)
    table = pd.read_csv(path)
    assert list(table.columns) == joints_csv_columns()
    assert list(table.columns[:5]) == ["frame", "time", "pelvis_x", "pelvis_y", "pelvis_z"]
    assert table.columns[-1] == "status" and len(table.columns) == 2 + 45 + 1
    np.testing.assert_array_equal(table["frame"], frames)
    np.testing.assert_allclose(table["time"], np.arange(5) / FPS, atol=1e-6)
    assert list(table["status"]) == statuses
    for name in JOINT_NAMES:
        xyz = table[[f"{name}_x", f"{name}_y", f"{name}_z"]].to_numpy()
        np.testing.assert_allclose(xyz, joints[:, J[name]], atol=1e-6)


def test_joints_csv_empty_and_single_frame(tmp_path: Path, body_rest: np.ndarray) -> None:
    empty = tmp_path / "empty.csv"
    write_joints_csv(empty, [], np.zeros((0, N_JOINTS, 3)), FPS, [])
    table = pd.read_csv(empty)
    assert list(table.columns) == joints_csv_columns() and len(table) == 0

    one = tmp_path / "one.csv"
    write_joints_csv(one, [7], body_rest[None], FPS)
    table = pd.read_csv(one, keep_default_na=False)
    assert len(table) == 1 and table["frame"][0] == 7 and table["time"][0] == 0.0
    assert table["status"][0] == ""
    assert table["head_z"][0] == pytest.approx(body_rest[J["head"], 2], abs=1e-6)


# --------------------------------------------------------------------------------------
# glTF mesh sequence
# --------------------------------------------------------------------------------------


def parse_glb(path: Path) -> tuple[dict, bytes]:
    """The JSON document and BIN chunk of a GLB, checking the container layout."""
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<III", data, 0)
    assert (magic, version, length) == (0x46546C67, 2, len(data))
    json_len, json_type = struct.unpack_from("<II", data, 12)
    assert json_type == 0x4E4F534A and json_len % 4 == 0
    document = json.loads(data[20 : 20 + json_len])
    bin_len, bin_type = struct.unpack_from("<II", data, 20 + json_len)
    assert bin_type == 0x004E4942 and bin_len % 4 == 0
    binary = data[28 + json_len : 28 + json_len + bin_len]
    assert 28 + json_len + bin_len == len(data)
    assert document["asset"]["version"] == "2.0"
    assert (
        document["buffers"][0]["byteLength"] <= bin_len < document["buffers"][0]["byteLength"] + 4
    )
    return document, binary


COMPONENTS = {"SCALAR": 1, "VEC3": 3}
DTYPES = {5126: np.float32, 5125: np.uint32}


def read_accessor(document: dict, binary: bytes, index: int) -> np.ndarray:
    """Decode an accessor, checking that it lies inside its buffer view and buffer."""
    acc = document["accessors"][index]
    view = document["bufferViews"][acc["bufferView"]]
    dtype = np.dtype(DTYPES[acc["componentType"]])
    n = COMPONENTS[acc["type"]]
    elem = dtype.itemsize * n
    stride = view.get("byteStride", elem)
    offset = acc.get("byteOffset", 0)
    assert offset % dtype.itemsize == 0 and view["byteOffset"] % dtype.itemsize == 0
    assert offset + stride * (acc["count"] - 1) + elem <= view["byteLength"]
    assert view["byteOffset"] + view["byteLength"] <= document["buffers"][0]["byteLength"]
    start = view["byteOffset"] + offset
    raw = np.frombuffer(binary, dtype=np.uint8, count=stride * (acc["count"] - 1) + elem,
                        offset=start)  # fmt: skip
    rows = np.lib.stride_tricks.as_strided(raw, shape=(acc["count"], elem), strides=(stride, 1))
    out = np.ascontiguousarray(rows).view(dtype).reshape(acc["count"], n)
    if "min" in acc:
        np.testing.assert_array_equal(out.min(axis=0), np.float32(acc["min"]))
        np.testing.assert_array_equal(out.max(axis=0), np.float32(acc["max"]))
    return out


def deforming_mesh(n_frames: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    base = sphere.vertices * 0.3 + [0.2, -0.1, 1.0]
    waves = np.sin(np.arange(n_frames)[:, None, None] * 0.4 + base[None] * 7.0) * 0.05
    vertices = base[None] + waves + rng.normal(scale=1e-3, size=(n_frames, *base.shape))
    return vertices, np.asarray(sphere.faces)


@pytest.mark.parametrize("up", ["+z", "+y"])
def test_mesh_sequence_structure_and_decoding(tmp_path: Path, up: str) -> None:
    n_frames = 7
    vertices, faces = deforming_mesh(n_frames)
    frames = np.arange(100, 100 + n_frames)
    path = tmp_path / "mesh.glb"
    write_mesh_sequence(path, vertices, faces, FPS, frames=frames, up=up)
    document, binary = parse_glb(path)

    mesh = document["meshes"][0]
    prim = mesh["primitives"][0]
    assert prim["mode"] == 4 and len(prim["targets"]) == n_frames
    assert len(mesh["weights"]) == n_frames
    assert mesh["extras"]["targetNames"] == [f"frame_{k:06d}" for k in frames]
    n_vertices = len(vertices[0])
    base = read_accessor(document, binary, prim["attributes"]["POSITION"])
    assert base.shape == (n_vertices, 3) and base.dtype == np.float32
    indices = read_accessor(document, binary, prim["indices"]).reshape(-1, 3)
    np.testing.assert_array_equal(indices, faces)
    expected = vertices @ up_rotation(up).T  # glTF is +Y up
    for k, target in enumerate(prim["targets"]):
        disp = read_accessor(document, binary, target["POSITION"])
        assert disp.shape == (n_vertices, 3)
        decoded = base + disp  # float32, as a viewer computes it
        # float32 precision: one rounding of coordinates of about 1 m (ulp 1.2e-7 m).
        np.testing.assert_allclose(decoded, expected[k], rtol=0, atol=3e-7)
        np.testing.assert_allclose(decoded @ up_rotation(up), vertices[k], rtol=0, atol=3e-7)
    # Byte lengths add up: base, indices, targets, times, weights.
    views = document["bufferViews"]
    target_view = views[document["accessors"][prim["targets"][0]["POSITION"]]["bufferView"]]
    assert target_view["byteLength"] == n_frames * n_vertices * 12
    assert target_view["byteStride"] == 12
    assert sum(v["byteLength"] for v in views) == document["buffers"][0]["byteLength"]

    anim = document["animations"][0]
    assert anim["channels"] == [{"sampler": 0, "target": {"node": 0, "path": "weights"}}]
    sampler = anim["samplers"][0]
    assert sampler["interpolation"] in ("LINEAR", "STEP")
    times = read_accessor(document, binary, sampler["input"]).ravel()
    np.testing.assert_allclose(times, np.arange(n_frames) / FPS, rtol=1e-6)
    weights = read_accessor(document, binary, sampler["output"]).reshape(n_frames, n_frames)
    np.testing.assert_array_equal(weights, np.eye(n_frames))
    assert document["nodes"][document["scenes"][0]["nodes"][0]]["mesh"] == 0

    # An independent glTF reader sees the first frame as the mesh.
    scene = trimesh.load(path, process=False)
    geom = next(iter(scene.geometry.values()))
    np.testing.assert_allclose(geom.vertices, expected[0], atol=3e-7)
    assert len(geom.faces) == len(faces)


def test_mesh_sequence_single_frame_and_empty(tmp_path: Path) -> None:
    vertices, faces = deforming_mesh(1)
    path = tmp_path / "one.glb"
    write_mesh_sequence(path, vertices, faces, FPS, up="+y")
    document, binary = parse_glb(path)
    prim = document["meshes"][0]["primitives"][0]
    assert len(prim["targets"]) == 1
    base = read_accessor(document, binary, prim["attributes"]["POSITION"])
    np.testing.assert_allclose(base, vertices[0], atol=3e-7)
    np.testing.assert_array_equal(
        read_accessor(document, binary, prim["targets"][0]["POSITION"]), 0
    )
    with pytest.raises(ValueError, match="at least one frame"):
        write_mesh_sequence(tmp_path / "none.glb", np.zeros((0, 5, 3)), faces[:1], FPS)
    assert not (tmp_path / "none.glb").exists()


# --------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------


def _one_line_error(excinfo: pytest.ExceptionInfo, *words: str) -> None:
    message = str(excinfo.value)
    assert "\n" not in message
    for word in words:
        assert word in message


def test_bad_input_raises_clear_errors(tmp_path: Path, body_rest: np.ndarray) -> None:
    joints = random_motion(body_rest, 3)
    with pytest.raises(ValueError) as excinfo:
        write_bvh(tmp_path / "a.bvh", joints[:, :14], body_rest, FPS)
    _one_line_error(excinfo, "joints", "(F, 15, 3)", "(3, 14, 3)")
    with pytest.raises(ValueError) as excinfo:
        joint_rotations(joints[0], body_rest)
    _one_line_error(excinfo, "joints", "(15, 3)")
    with pytest.raises(ValueError) as excinfo:
        write_bvh(tmp_path / "a.bvh", joints, body_rest[:3], FPS)
    _one_line_error(excinfo, "rest_joints")
    with pytest.raises(ValueError) as excinfo:
        write_bvh(tmp_path / "a.bvh", joints, body_rest, FPS, up="z+")
    _one_line_error(excinfo, "up", "+z")
    with pytest.raises(ValueError) as excinfo:
        write_bvh(tmp_path / "a.bvh", joints, body_rest, 0.0)
    _one_line_error(excinfo, "fps")
    bad = joints.copy()
    bad[1, 4, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        write_joints_csv(tmp_path / "a.csv", [0, 1, 2], bad, FPS)
    with pytest.raises(ValueError) as excinfo:
        write_joints_csv(tmp_path / "a.csv", [0, 1], joints, FPS)
    _one_line_error(excinfo, "frames")
    vertices, faces = deforming_mesh(2)
    with pytest.raises(ValueError) as excinfo:
        write_mesh_sequence(tmp_path / "a.glb", vertices, faces + len(vertices[0]), FPS)
    _one_line_error(excinfo, "faces")
    with pytest.raises(ValueError) as excinfo:
        write_mesh_sequence(tmp_path / "a.glb", vertices[0], faces, FPS)
    _one_line_error(excinfo, "vertices", "(F, V, 3)")
    assert not list(tmp_path.iterdir())  # nothing half-written


# --------------------------------------------------------------------------------------
# export_fits
# --------------------------------------------------------------------------------------


def write_fits(folder: Path, rest: np.ndarray, frames: list[int]) -> list[Path]:
    vertices, faces = deforming_mesh(len(frames))
    joints = stretch_bones(random_motion(rest, len(frames)), spread=0.02)
    paths = []
    for k, frame in enumerate(frames):
        path = folder / f"{frame:06d}.npz"
        save_fit(
            path,
            None,
            vertices=vertices[k],
            faces=faces,
            joints=joints[k],
            patch_R=np.broadcast_to(np.eye(3), (4, 3, 3)),
            patch_t=np.zeros((4, 3)),
            energy={},
            iterations=3,
            status="reference" if k == 0 else "ok",
            method="huang2013",
            frame=frame,
        )
        paths.append(path)
    return paths


def test_export_fits_writes_all_three(tmp_path: Path, body_rest: np.ndarray) -> None:
    fits = write_fits(tmp_path, body_rest, [3, 4, 5, 6])
    _, faces = deforming_mesh(1)
    out = tmp_path / "export"
    result = export_fits(fits, faces, body_rest, FPS, "+z", out)
    assert sorted(p.name for p in out.iterdir()) == ["joints.csv", "mesh.glb", "skeleton.bvh"]
    assert result["frames"] == 4 and result["bvh"] == out / "skeleton.bvh"
    table = pd.read_csv(out / "joints.csv")
    assert list(table["frame"]) == [3, 4, 5, 6]
    assert list(table["status"]) == ["reference", "ok", "ok", "ok"]
    joints = np.stack([np.load(p)["joints"] for p in fits]).astype(np.float64)
    err = np.linalg.norm(reimported_joints(out / "skeleton.bvh", "+z") - joints, axis=-1)
    assert result["bvh_error_mm"]["max"] == pytest.approx(err.max() * 1e3, abs=0.01)
    document, _ = parse_glb(out / "mesh.glb")
    assert len(document["meshes"][0]["primitives"][0]["targets"]) == 4


def test_export_fits_bad_input(tmp_path: Path, body_rest: np.ndarray) -> None:
    fits = write_fits(tmp_path, body_rest, [0, 1, 3])
    _, faces = deforming_mesh(1)
    with pytest.raises(InputError) as excinfo:
        export_fits(fits, faces, body_rest, FPS, "+z", tmp_path / "out")
    _one_line_error(excinfo, "000003.npz", "evenly spaced")
    with pytest.raises(InputError, match="no fit files"):
        export_fits([], faces, body_rest, FPS, "+z", tmp_path / "out")
    with pytest.raises(InputError, match="file not found"):
        export_fits([tmp_path / "missing.npz"], faces, body_rest, FPS, "+z", tmp_path / "out")
    with pytest.raises(InputError, match="rest_joints"):
        export_fits(fits[:2], faces, body_rest[:5], FPS, "+z", tmp_path / "out")
