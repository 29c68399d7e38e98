"""Tests of the built-in body asset, forward kinematics and skinning."""

from __future__ import annotations

import importlib.util
import json
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import trimesh

from perfcap.body import RESOLUTIONS, available_builds, forward_kinematics, load_body, pose_body
from perfcap.errors import InputError
from perfcap.skeleton import JOINT_NAMES, N_JOINTS, PARENTS, PART_JOINTS, parts_from_weights

REPO_ROOT = Path(__file__).resolve().parents[1]
ASSET = Path(str(resources.files("perfcap").joinpath("assets", "body.npz")))
MAKEHUMAN = REPO_ROOT.parent / "shared" / "data" / "makehuman"
HEAD = JOINT_NAMES.index("head")

needs_makehuman = pytest.mark.skipif(
    not (MAKEHUMAN / "base.obj").is_file(),
    reason=f"MakeHuman source data not found at {MAKEHUMAN} (only needed to rebuild the asset)",
)


def random_rotations(rng: np.random.Generator, n: int, max_angle: float = np.pi) -> np.ndarray:
    """Random rotation matrices (Rodrigues), (n, 3, 3)."""
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(0.2, max_angle, size=n)
    K = np.zeros((n, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K -= K.transpose(0, 2, 1)
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * K + (1 - c) * K @ K


def identity_pose() -> np.ndarray:
    return np.broadcast_to(np.eye(3), (N_JOINTS, 3, 3)).copy()


def subtree(j: int) -> np.ndarray:
    """Joint j and all its descendants, as a boolean mask."""
    mask = np.zeros(N_JOINTS, dtype=bool)
    mask[j] = True
    for k in range(N_JOINTS):  # parents come before children
        if PARENTS[k] >= 0 and mask[PARENTS[k]]:
            mask[k] = True
    return mask


def winding_number(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Generalised winding number of points w.r.t. a closed mesh (1 inside, 0 outside).

    Used instead of ``trimesh.contains``, which needs the optional ``rtree`` package.
    """
    a, b, c = (vertices[faces[:, k]][None] - points[:, None] for k in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
    det = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
    dot = lambda x, y: np.einsum("pfi,pfi->pf", x, y)  # noqa: E731
    den = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb
    return 2.0 * np.arctan2(det, den).sum(axis=1) / (4.0 * np.pi)


def as_trimesh(body) -> trimesh.Trimesh:
    return trimesh.Trimesh(body.vertices, body.faces, process=False)


# --------------------------------------------------------------------------- the asset


def test_asset_file_is_compact_and_pickle_free():
    assert ASSET.stat().st_size <= 5_000_000
    with np.load(ASSET, allow_pickle=False) as npz:
        names = set(npz.files)
        builds = [str(b) for b in npz["builds"]]
        assert npz["faces"].dtype == np.int32 and npz["weights"].dtype == np.float32
        assert npz["labels"].dtype == np.int8 and npz["track_index"].dtype == np.int32
    expected = {"faces", "weights", "labels", "track_index", "track_faces", "builds"}
    expected |= {f"{kind}_{b}" for b in builds for kind in ("vertices", "joints")}
    assert names == expected


def test_available_builds():
    assert available_builds() == ("average", "heavy", "slim")


@pytest.mark.parametrize("kwargs", [{"build": "chubby"}, {"resolution": "low"}])
def test_unknown_build_or_resolution_is_a_one_line_input_error(kwargs):
    with pytest.raises(InputError) as info:
        load_body(**kwargs)
    message = str(info.value)
    assert "\n" not in message
    valid = available_builds() if "build" in kwargs else RESOLUTIONS
    assert all(name in message for name in valid)


def test_body_dtypes_and_shapes():
    body = load_body()
    V = body.vertices.shape[0]
    assert body.vertices.shape == (V, 3) and body.vertices.dtype == np.float64
    assert body.faces.dtype == np.int64 and body.faces.max() == V - 1
    assert body.weights.shape == (V, N_JOINTS) and body.weights.dtype == np.float64
    assert body.labels.shape == (V,) and body.labels.dtype == np.int64
    assert body.joints.shape == (N_JOINTS, 3) and body.joints.dtype == np.float64
    assert (body.build, body.resolution) == ("average", "full")


def test_loaded_arrays_are_independent_copies():
    body = load_body()
    body.vertices[:] = 0.0
    assert np.ptp(load_body().vertices[:, 2]) > 1.0


@pytest.mark.parametrize("build", ["average", "heavy", "slim"])
@pytest.mark.parametrize("resolution", ["full", "track"])
def test_weights_sum_to_one_and_labels_follow_them(build, resolution):
    body = load_body(build, resolution)
    assert np.all(body.weights >= 0)
    np.testing.assert_allclose(body.weights.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(body.labels, parts_from_weights(body.weights))


def test_stored_weights_sum_to_one_in_float32():
    with np.load(ASSET, allow_pickle=False) as npz:
        np.testing.assert_allclose(npz["weights"].sum(axis=1), 1.0, rtol=0, atol=1e-6)


@pytest.mark.parametrize("build", ["average", "heavy", "slim"])
@pytest.mark.parametrize("resolution", ["full", "track"])
def test_meshes_are_closed_single_outward_and_clean(build, resolution):
    mesh = as_trimesh(load_body(build, resolution))
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0
    assert mesh.euler_number == 2  # one closed genus-0 piece
    assert len(trimesh.graph.connected_components(mesh.face_adjacency)) == 1
    assert mesh.area_faces.min() > 0


def test_tracking_mesh_is_a_vertex_subset_of_about_5000():
    full, track = load_body("heavy"), load_body("heavy", "track")
    assert 4000 <= track.vertices.shape[0] <= 6000
    with np.load(ASSET, allow_pickle=False) as npz:
        index = npz["track_index"]
    assert np.unique(index).size == index.size
    np.testing.assert_array_equal(track.vertices, full.vertices[index])
    np.testing.assert_array_equal(track.labels, full.labels[index])
    np.testing.assert_array_equal(track.joints, full.joints)


def test_builds_have_plausible_heights_and_ordered_volumes():
    volume = {}
    for build in available_builds():
        body = load_body(build)
        assert body.vertices[:, 2].min() == 0.0  # standing on the floor
        np.testing.assert_allclose(body.joints[0, :2], 0.0, atol=1e-6)  # pelvis on the z axis
        assert 1.5 <= body.vertices[:, 2].max() <= 2.0
        volume[build] = as_trimesh(body).volume
    assert volume["heavy"] > 1.05 * volume["average"] > 1.05**2 * volume["slim"]


def test_skeleton_layout_is_upright_and_left_is_plus_x():
    j = dict(zip(JOINT_NAMES, load_body().joints, strict=True))
    assert j["ankle_l"][2] < j["knee_l"][2] < j["hip_l"][2] < j["pelvis"][2]
    assert j["pelvis"][2] < j["neck"][2] < j["head"][2]
    assert j["wrist_l"][2] < j["elbow_l"][2] < j["shoulder_l"][2] < j["neck"][2]
    for side in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"):
        assert j[f"{side}_l"][0] > 0.05 and j[f"{side}_r"][0] < -0.05
        np.testing.assert_allclose(j[f"{side}_l"] * [-1, 1, 1], j[f"{side}_r"], atol=1e-3)


def test_joints_inside_body_except_crown_just_above_scalp():
    body = load_body()
    w = winding_number(body.vertices, body.faces, body.joints)
    inner = np.arange(N_JOINTS) != HEAD
    np.testing.assert_allclose(w[inner], 1.0, atol=1e-6)
    # The crown (tail of MakeHuman's head bone) sits a few mm above the top of the scalp.
    assert w[HEAD] < 0.5
    top = body.vertices[:, 2].max()
    assert 0.0 < body.joints[HEAD, 2] - top < 0.01


def test_part_labels_cover_all_ten_parts_sensibly():
    body = load_body()
    assert set(np.unique(body.labels)) == set(PART_JOINTS)
    assert set(np.unique(load_body(resolution="track").labels)) == set(PART_JOINTS)
    # A chest point (front of the torso, between shoulders and pelvis) is torso.
    j = body.joints
    chest = (np.abs(body.vertices[:, 0]) < 0.05) & (np.abs(body.vertices[:, 2] - 1.25) < 0.02)
    assert chest.sum() > 10 and np.all(body.labels[chest] == 0)
    # Upper-arm vertices lie outside the shoulder joints' inner side and above the elbows.
    upper_arm_l = body.vertices[body.labels == JOINT_NAMES.index("shoulder_l")]
    assert upper_arm_l[:, 0].min() > 0.5 * j[JOINT_NAMES.index("shoulder_l"), 0]
    assert upper_arm_l[:, 2].min() > j[JOINT_NAMES.index("elbow_l"), 2] - 0.05


# --------------------------------------------------------------------------- posing


@pytest.mark.parametrize("resolution", ["full", "track"])
def test_rest_pose_reproduces_the_asset(resolution):
    body = load_body("slim", resolution)
    vertices, joints = pose_body(body, identity_pose(), np.zeros(3))
    np.testing.assert_allclose(vertices, body.vertices, rtol=0, atol=1e-12)
    np.testing.assert_allclose(joints, body.joints, rtol=0, atol=1e-12)


def test_root_translation_moves_everything_rigidly():
    body = load_body(resolution="track")
    shift = np.array([0.3, -1.2, 0.05])
    vertices, joints = pose_body(body, identity_pose(), shift)
    np.testing.assert_allclose(vertices, body.vertices + shift, rtol=0, atol=1e-12)
    np.testing.assert_allclose(joints, body.joints + shift, rtol=0, atol=1e-12)


def test_forward_kinematics_preserves_bone_lengths():
    rng = np.random.default_rng(20130701)
    rest = load_body().joints
    rest_len = np.linalg.norm(rest[1:] - rest[PARENTS[1:]], axis=1)
    for _ in range(5):
        joints, glob = forward_kinematics(rest, random_rotations(rng, N_JOINTS), rng.normal(size=3))
        np.testing.assert_allclose(
            np.linalg.norm(joints[1:] - joints[PARENTS[1:]], axis=1), rest_len, atol=1e-12
        )
        np.testing.assert_allclose(
            glob @ glob.transpose(0, 2, 1), np.broadcast_to(np.eye(3), glob.shape), atol=1e-12
        )


def test_forward_kinematics_batches_over_frames():
    rng = np.random.default_rng(7)
    rest = load_body().joints
    local = random_rotations(rng, 3 * N_JOINTS).reshape(3, N_JOINTS, 3, 3)
    shift = rng.normal(size=(3, 3))
    joints, _ = forward_kinematics(rest, local, shift)
    for f in range(3):
        np.testing.assert_allclose(joints[f], forward_kinematics(rest, local[f], shift[f])[0])


@pytest.mark.parametrize("joint", range(N_JOINTS), ids=JOINT_NAMES)
def test_rotating_one_joint_moves_exactly_its_weighted_subtree(joint):
    rng = np.random.default_rng(100 + joint)
    body = load_body()
    local = identity_pose()
    local[joint] = random_rotations(rng, 1)[0]
    vertices, joints = pose_body(body, local, np.zeros(3))
    moved = np.linalg.norm(vertices - body.vertices, axis=1) > 1e-12
    influenced = body.weights[:, subtree(joint)].sum(axis=1) > 0
    np.testing.assert_array_equal(moved, influenced)
    # Joints: only the strict descendants move; the rotated joint itself stays.
    joint_moved = np.linalg.norm(joints - body.joints, axis=1) > 1e-12
    descendants = subtree(joint)
    descendants[joint] = False
    np.testing.assert_array_equal(joint_moved, descendants)


def test_pose_body_rejects_wrong_shapes():
    with pytest.raises(ValueError, match="15, 3, 3"):
        pose_body(load_body(resolution="track"), np.eye(3), np.zeros(3))


# --------------------------------------------------------------------------- rebuild


def _build_script():
    spec = importlib.util.spec_from_file_location(
        "build_body_asset", REPO_ROOT / "scripts" / "build_body_asset.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@needs_makehuman
def test_rebuilding_the_asset_reproduces_the_committed_arrays():
    # About 3 s: obj/json parsing, three shapes, one pymeshlab decimation.
    arrays = _build_script().build_asset(MAKEHUMAN, verbose=False)
    with np.load(ASSET, allow_pickle=False) as npz:
        assert set(npz.files) == set(arrays)
        for name, value in arrays.items():
            assert npz[name].dtype == value.dtype, name
            np.testing.assert_array_equal(npz[name], value, err_msg=name)


@needs_makehuman
def test_default_shape_joints_match_the_rig_default_positions():
    script = _build_script()
    rig = json.loads((MAKEHUMAN / "rig.default.json").read_text())
    body = load_body()
    stored = script.rig_default_joints(rig)
    # The asset is shifted to the floor and the pelvis axis; compare up to that shift.
    offset = (body.joints - stored).mean(axis=0)
    np.testing.assert_allclose(body.joints - offset, stored, atol=0.002)
