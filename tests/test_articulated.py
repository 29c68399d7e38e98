"""Tests of the skeleton-only ``articulated_icp`` baseline (perfcap.articulated)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from perfcap.articulated import (
    N_UNKNOWNS,
    ArticulatedState,
    apply_update,
    articulated_jacobian,
    fit_articulated,
    pose_articulated,
    rest_articulated_state,
    vertex_normals,
)
from perfcap.body import load_body, pose_body
from perfcap.skeleton import CHILDREN, JOINT_NAMES, N_JOINTS

WRIST_L = JOINT_NAMES.index("wrist_l")
ELBOW_L = JOINT_NAMES.index("elbow_l")


@pytest.fixture(scope="module")
def track():
    """The ~5000-vertex tracking body (the model being fitted)."""
    return load_body("average", "track")


@pytest.fixture(scope="module")
def full():
    """The full-resolution body (same skeleton and weights): the targets' source."""
    return load_body("average", "full")


@pytest.fixture(scope="module")
def mean_edge(track) -> float:
    f = track.faces
    pairs = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    a, b = np.unique(pairs, axis=0).T
    return float(np.linalg.norm(track.vertices[a] - track.vertices[b], axis=1).mean())


def rotation(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of one angle-axis vector (Rodrigues)."""
    theta = np.linalg.norm(w)
    if theta == 0:
        return np.eye(3)
    k = w / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K


def small_pose(seed: int, joints: tuple[int, ...], degrees=(10.0, 20.0), shift=0.03):
    """A known pose: the given joints rotated by 10-20 degrees about random axes and
    the root moved by ``shift`` metres in a random direction."""
    rng = np.random.default_rng(seed)
    local = np.tile(np.eye(3), (N_JOINTS, 1, 1))
    for j in joints:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        local[j] = rotation(np.deg2rad(rng.uniform(*degrees)) * axis)
    t = rng.normal(size=3)
    return ArticulatedState(local, shift * t / np.linalg.norm(t))


def sample_surface(vertices, faces, n, rng):
    """``n`` area-uniform points on a mesh, with interpolated unit normals."""
    tri = vertices[faces]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    face = rng.choice(len(faces), size=n, p=area / area.sum())
    a, b = rng.random(n), rng.random(n)
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    bary = np.stack([1 - a - b, a, b], axis=1)
    points = np.einsum("nk,nkc->nc", bary, tri[face])
    normals = np.einsum("nk,nkc->nc", bary, vertex_normals(vertices, faces)[faces[face]])
    return points, normals / np.linalg.norm(normals, axis=1, keepdims=True)


def targets_for(full, state, n=10_000, seed=0):
    """Targets sampled on the full-resolution body in ``state`` (no copy of a model vertex)."""
    posed, _, _ = pose_articulated(full.vertices, full.weights, full.joints, state)
    return sample_surface(posed, full.faces, n, np.random.default_rng(seed))


def fit(track, points, normals, init, mean_edge, **options):
    return fit_articulated(
        track.vertices,
        track.faces,
        track.weights,
        track.joints,
        points,
        normals,
        init,
        mean_edge,
        **options,
    )


# --- state and kinematics -------------------------------------------------------------


def test_rest_state_poses_the_rest_body(track):
    state = rest_articulated_state()
    assert state.local_rotations.shape == (N_JOINTS, 3, 3)
    np.testing.assert_array_equal(state.root_translation, np.zeros(3))
    vertices, joints, _ = pose_articulated(track.vertices, track.weights, track.joints, state)
    np.testing.assert_allclose(vertices, track.vertices, atol=1e-12)
    np.testing.assert_allclose(joints, track.joints, atol=1e-12)


def test_pose_matches_body_module(track):
    state = small_pose(3, (1, 4, 10))
    vertices, joints, _ = pose_articulated(track.vertices, track.weights, track.joints, state)
    ref_vertices, ref_joints = pose_body(track, state.local_rotations, state.root_translation)
    np.testing.assert_array_equal(vertices, ref_vertices)
    np.testing.assert_array_equal(joints, ref_joints)


def test_state_rejects_bad_shapes():
    with pytest.raises(ValueError, match="local_rotations"):
        ArticulatedState(np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="root_translation"):
        ArticulatedState(np.tile(np.eye(3), (N_JOINTS, 1, 1)), np.zeros(2))


def test_state_owns_its_arrays():
    local = np.tile(np.eye(3), (N_JOINTS, 1, 1))
    state = ArticulatedState(local, np.zeros(3))
    local[0] = 0.0
    np.testing.assert_array_equal(state.local_rotations[0], np.eye(3))


def test_update_rotates_the_subtree_about_the_joint(track):
    """A left update of joint j turns j's descendants about p_j and leaves the rest alone."""
    state = small_pose(5, (3, 9))
    _, joints, _ = pose_articulated(track.vertices, track.weights, track.joints, state)
    delta = np.zeros(N_UNKNOWNS)
    w = np.array([0.1, -0.2, 0.3])
    delta[3 + 3 * ELBOW_L : 6 + 3 * ELBOW_L] = w
    after = apply_update(state, delta, track.joints)
    _, moved, _ = pose_articulated(track.vertices, track.weights, track.joints, after)
    inside = [ELBOW_L, *CHILDREN[ELBOW_L]]
    outside = [j for j in range(N_JOINTS) if j not in inside]
    np.testing.assert_allclose(moved[outside], joints[outside], atol=1e-12)
    p = joints[ELBOW_L]
    np.testing.assert_allclose(moved[WRIST_L], p + rotation(w) @ (joints[WRIST_L] - p), atol=1e-12)


def test_jacobian_matches_central_differences(track):
    """The analytic LBS Jacobian against central differences of the exact update."""
    rng = np.random.default_rng(11)
    local = np.stack([rotation(rng.normal(scale=0.4, size=3)) for _ in range(N_JOINTS)])
    state = ArticulatedState(local, rng.normal(scale=0.05, size=3))
    sub = rng.choice(len(track.vertices), size=600, replace=False)
    v0, w = track.vertices[sub], track.weights[sub]
    J = articulated_jacobian(v0, w, track.joints, state)
    assert J.shape == (len(sub), 3, N_UNKNOWNS)
    eps = 1e-6
    for k in range(N_UNKNOWNS):
        step = np.zeros(N_UNKNOWNS)
        step[k] = eps
        plus = pose_articulated(v0, w, track.joints, apply_update(state, step, track.joints))[0]
        minus = pose_articulated(v0, w, track.joints, apply_update(state, -step, track.joints))[0]
        fd = (plus - minus) / (2 * eps)
        scale = max(np.abs(J[:, :, k]).max(), 1e-12)
        assert np.abs(fd - J[:, :, k]).max() <= 1e-6 * scale, f"column {k}"


# --- fitting ------------------------------------------------------------------------------

POSES = [
    (0, (3, 4, 9, 10)),  # left arm and left leg
    (1, (1, 6, 12, 13)),  # neck (moves both arms), right arm, right leg
    (2, (4, 7, 11, 14)),  # elbows and ankles (two leaves)
    (3, (1, 3, 4, 9, 10)),  # compound: neck + left shoulder + elbow, left leg
]


@pytest.mark.parametrize(("seed", "joints"), POSES)
def test_fit_recovers_a_small_pose_from_rest(track, full, mean_edge, seed, joints):
    truth = small_pose(seed, joints)
    points, normals = targets_for(full, truth, seed=seed)
    true_vertices, true_joints, _ = pose_articulated(
        track.vertices, track.weights, track.joints, truth
    )
    assert np.linalg.norm(track.vertices - true_vertices, axis=1).max() > 0.05  # far from rest
    result = fit(track, points, normals, rest_articulated_state(), mean_edge, iterations=30)
    assert result.status == "ok"
    assert 1 <= result.iterations < 30  # stopped by the convergence rule
    assert result.energy.shape == (result.iterations,)
    assert result.energy[-1] < 0.05 * result.energy[0]
    joint_error = np.linalg.norm(result.joints - true_joints, axis=1)
    vertex_error = np.linalg.norm(result.vertices - true_vertices, axis=1)
    assert joint_error.max() < 0.01
    assert vertex_error.mean() < 0.002
    assert vertex_error.max() < 0.005
    skinned, _, _ = pose_articulated(track.vertices, track.weights, track.joints, result.state)
    np.testing.assert_array_equal(result.vertices, skinned)


def test_fit_tracks_a_frame_step_with_default_iterations(track, full, mean_edge):
    """Warm start from the previous pose, as the tracker does: the default 10 iterations."""
    previous = small_pose(7, (3, 4, 9, 10))
    step = small_pose(8, (3, 4, 6, 10, 13), degrees=(4.0, 8.0), shift=0.02)
    truth = ArticulatedState(
        previous.local_rotations @ step.local_rotations,
        previous.root_translation + step.root_translation,
    )
    points, normals = targets_for(full, truth, seed=8)
    _, true_joints, _ = pose_articulated(track.vertices, track.weights, track.joints, truth)
    result = fit(track, points, normals, previous, mean_edge)
    assert result.status == "ok"
    assert result.iterations <= 10
    assert np.linalg.norm(result.joints - true_joints, axis=1).max() < 0.01


def test_point_to_point_option_improves_the_pose(track, full, mean_edge):
    """The slower residual still reduces the error (module docstring: it needs more)."""
    truth = small_pose(0, (3, 4, 9, 10))
    points, normals = targets_for(full, truth, n=4000)
    _, true_joints, _ = pose_articulated(track.vertices, track.weights, track.joints, truth)
    init = rest_articulated_state()
    result = fit(track, points, normals, init, mean_edge, point_to_plane=False)
    before = np.linalg.norm(track.joints - true_joints, axis=1).max()
    after = np.linalg.norm(result.joints - true_joints, axis=1).max()
    assert result.status == "ok"
    assert after < 0.5 * before


def test_rigid_first_iteration_moves_the_root_only(track, full, mean_edge):
    truth = small_pose(4, (3, 10))
    points, normals = targets_for(full, truth, n=3000)
    result = fit(track, points, normals, rest_articulated_state(), mean_edge, iterations=1)
    assert result.iterations == 1
    np.testing.assert_array_equal(result.state.local_rotations[1:], np.eye(3)[None].repeat(14, 0))
    assert np.linalg.norm(result.state.root_translation) > 0.01


def test_rigid_motion_is_recovered(track, full, mean_edge):
    """A pure rigid displacement of the whole body."""
    local = np.tile(np.eye(3), (N_JOINTS, 1, 1))
    local[0] = rotation(np.deg2rad(8.0) * np.array([0.3, -0.2, 0.93]))
    truth = ArticulatedState(local, np.array([0.04, -0.03, 0.02]))
    points, normals = targets_for(full, truth, seed=5)
    _, true_joints, _ = pose_articulated(track.vertices, track.weights, track.joints, truth)
    result = fit(track, points, normals, rest_articulated_state(), mean_edge, iterations=20)
    assert np.linalg.norm(result.joints - true_joints, axis=1).max() < 0.003


def test_joint_without_targets_keeps_its_rotation(track, full, mean_edge):
    """Damping holds directions no target constrains: no target within reach of the
    left hand leaves the wrist's local rotation exactly where it started."""
    truth = small_pose(3, (3, 9, 13), degrees=(5.0, 10.0))
    points, normals = targets_for(full, truth, seed=7)
    true_vertices, true_joints, _ = pose_articulated(
        track.vertices, track.weights, track.joints, truth
    )
    hand = true_vertices[track.weights[:, WRIST_L] > 0]
    far = cKDTree(hand).query(points)[0] > 4 * mean_edge
    local = np.tile(np.eye(3), (N_JOINTS, 1, 1))
    local[WRIST_L] = rotation(np.array([0.2, 0.0, 0.0]))
    init = ArticulatedState(local, np.zeros(3))
    result = fit(track, points[far], normals[far], init, mean_edge, iterations=30, max_distance=2.0)
    assert result.status == "ok"
    np.testing.assert_allclose(result.state.local_rotations[WRIST_L], local[WRIST_L], atol=1e-9)
    others = [j for j in range(N_JOINTS) if j != WRIST_L]
    assert np.linalg.norm(result.joints[others] - true_joints[others], axis=1).max() < 0.01


def test_empty_targets_keep_the_init_pose(track, mean_edge):
    init = small_pose(2, (4,))
    empty = np.zeros((0, 3))
    result = fit(track, empty, empty, init, mean_edge)
    assert result.status == "no-targets"
    assert result.iterations == 0
    assert result.energy.shape == (0,)
    np.testing.assert_array_equal(result.state.local_rotations, init.local_rotations)
    np.testing.assert_array_equal(result.state.root_translation, init.root_translation)
    expected, joints, _ = pose_articulated(track.vertices, track.weights, track.joints, init)
    np.testing.assert_array_equal(result.vertices, expected)
    np.testing.assert_array_equal(result.joints, joints)


def test_targets_out_of_reach_count_as_no_targets(track, mean_edge):
    init = rest_articulated_state()
    points = np.array([[10.0, 10.0, 10.0], [11.0, 10.0, 10.0]])
    normals = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    result = fit(track, points, normals, init, mean_edge)
    assert result.status == "no-targets"
    np.testing.assert_array_equal(result.state.local_rotations, init.local_rotations)


def test_fit_is_deterministic(track, full, mean_edge):
    truth = small_pose(1, (3, 12))
    points, normals = targets_for(full, truth, n=4000, seed=2)
    a = fit(track, points, normals, rest_articulated_state(), mean_edge)
    b = fit(track, points, normals, rest_articulated_state(), mean_edge)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.state.local_rotations, b.state.local_rotations)
    np.testing.assert_array_equal(a.energy, b.energy)


def test_bad_inputs_are_rejected(track, mean_edge):
    init = rest_articulated_state()
    points = np.zeros((4, 3))
    with pytest.raises(ValueError, match="normals"):
        fit(track, points, np.zeros((3, 3)), init, mean_edge)
    with pytest.raises(ValueError, match="mean_edge"):
        fit(track, points, points, init, 0.0)
    with pytest.raises(ValueError, match="matching"):
        fit(track, points, points, init, mean_edge, matching="sideways")
    with pytest.raises(ValueError, match="skin_weights"):
        fit_articulated(
            track.vertices,
            track.faces,
            track.weights[:, :3],
            track.joints,
            points,
            points,
            init,
            mean_edge,
        )
