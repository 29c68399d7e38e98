"""First-frame registration (perfcap.register): geometry helpers, bars on synthetic first
frames that break the tracker's own assumptions, and the one-line errors."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from perfcap import register as R
from perfcap.articulated import rest_articulated_state
from perfcap.body import forward_kinematics
from perfcap.config import section_defaults
from perfcap.dataset import open_dataset
from perfcap.errors import InputError
from perfcap.evaluate import joint_error, surface_error
from perfcap.hull import carve_hull
from perfcap.io import read_mesh
from perfcap.motion import make_motion
from perfcap.register.fit import limit_violations
from perfcap.register.search import (
    ARM_BONES,
    BONES,
    bone_radii,
    interpenetration,
    segment_distances,
)
from perfcap.register.subject import J, pose, set_direction, shape_subject
from perfcap.shape import Shape
from perfcap.skeleton import parts_from_weights
from perfcap.stages import frame_masks
from perfcap.synth import write_synthetic_dataset

WOMAN = {
    "gender": 0.15,
    "muscle": 0.35,
    "weight": 0.7,
    "stature": 1.56,
    "thigh": 1.08,
    "torso": 0.94,
    "forearm": 1.05,
}
MAN = {
    "gender": 0.9,
    "muscle": 0.8,
    "weight": 0.35,
    "stature": 1.93,
    "upper_arm": 1.1,
    "shin": 0.93,
    "shoulders": 1.1,
}
# Tracking 10 frames of MAN's kick (see the test): measured 1.9 mm from the true model and
# 2.9 mm from the registered one, its shape fitted over frames 0, 3, 6 and 9 (3.8 mm with
# frame 0 alone, 13-17 mm before the late hull term held only vertices outside the hull
# and the shape prior weighed the silhouettes' residuals). Bounds about 2x.
TRUE_TRACK_BOUND_MM = 5.0
REGISTERED_TRACK_BOUND_MM = 6.0
# MAN's crossed arms fitted from the true pose and shape (see the test): measured 2.2 mm
# and forearm scale 1.015 (true 1.0); with the upper arms' roll at the full twist prior
# and no hinge prior, 4.7 mm and 1.059.
JOINT_FROM_TRUTH_MM = 3.5
FOREARM_FROM_TRUTH = 0.04


def synth(out: Path, frames: int = 1, **changes) -> Path:
    """A synthetic dataset without its true model (the registration must make one)."""
    p = section_defaults("synth")
    noise = changes.pop("noise", None)
    p.update(frames=frames, width=640, height=480, model=False, **changes)
    if noise:
        p["noise"] = {**p["noise"], **noise}
    write_synthetic_dataset(out, p, name=out.name)
    return out


def register(path: Path, frame: int = 0, **options):
    ds = open_dataset(path)
    masks = frame_masks(ds, frame)
    hull = carve_hull(ds.cameras, masks, frame=frame)
    reg = R.register_frame(
        ds.cameras,
        masks,
        hull.vertices,
        hull.faces,
        hull.normals,
        ds.up,
        hull.voxel_size,
        frame,
        R.RegisterOptions(**options),
    )
    truth = ds.groundtruth_joints()[1][frame]
    tv, tf, _ = read_mesh(ds.groundtruth_mesh_path(frame))
    return reg, 1000 * joint_error(reg.joints, truth), 1000 * surface_error(reg.vertices, tv, tf)[0]


# --------------------------------------------------------------------------- helpers


def test_segment_distances_against_brute_force():
    rng = np.random.default_rng(0)
    p1, q1, p2, q2 = (rng.normal(size=(50, 3)) for _ in range(4))
    d = segment_distances(p1, q1, p2, q2)
    t = np.linspace(0, 1, 401)
    for k in range(50):
        a = p1[k] + t[:, None] * (q1[k] - p1[k])
        b = p2[k] + t[:, None] * (q2[k] - p2[k])
        brute = np.min(np.linalg.norm(a[:, None] - b[None], axis=2))
        assert d[k] == pytest.approx(brute, abs=5e-3)


@pytest.mark.parametrize(
    "shape", [Shape(), Shape(gender=1.0, weight=0.9, stature=1.95), Shape(gender=0.0, weight=0.1)]
)
def test_arm_radii_are_the_girth_alongside_each_bone(shape):
    """Against the median distance to the bone of the part's vertices around its middle
    (a fifth of its length): measured within 9 % for the upper arms and forearms of
    every build; the hand counted in made a forearm 2.6 times too thick. (The shins keep
    their feet on purpose: see :func:`perfcap.register.search.bone_radii`.)"""
    subject = shape_subject(shape)
    labels = parts_from_weights(subject.weights)
    radii = bone_radii(subject)
    assert len(ARM_BONES) == 4
    for k in ARM_BONES:
        a, b = BONES[k]
        p, axis = subject.joints[a], subject.joints[b] - subject.joints[a]
        v = subject.vertices[labels == a]
        t = (v - p) @ axis / (axis @ axis)
        d = np.linalg.norm(v - p - t[:, None] * axis, axis=1)
        assert radii[k] == pytest.approx(np.median(d[np.abs(t - 0.5) < 0.1]), rel=0.25)


def test_truly_crossed_forearms_do_not_interpenetrate_and_one_through_the_other_does():
    subject = shape_subject(Shape(gender=1.0, weight=0.9))
    clip = make_motion("arms_cross", subject.joints, 90)
    joints, _ = forward_kinematics(
        subject.joints, clip.local_rotations[45], clip.root_translation[45]
    )
    radii = bone_radii(subject)
    assert interpenetration(joints, radii).max() == 0.0
    # The left forearm moved onto the right one, 1 cm off: a near-full crossing (0.91).
    through = joints.copy()
    offset = joints[J["elbow_r"]] - joints[J["elbow_l"]] + [0.0, 0.0, 0.01]
    through[[J["elbow_l"], J["wrist_l"]]] += offset
    assert interpenetration(through, radii).max() > 0.8


def stamped(camera, points: np.ndarray) -> np.ndarray:
    """A whole image with a 2x2 stamp at each point in front of the camera, point by point."""
    image = np.zeros((camera.height, camera.width), bool)
    pixels, depth = camera.project(points)
    for (x, y), z in zip(pixels, depth, strict=True):
        if z > 0:
            u, v = int(np.floor(x)), int(np.floor(y))
            image[max(v, 0) : max(v + 2, 0), max(u, 0) : max(u + 2, 0)] = True
    return image


def test_batch_scores_against_drawing_each_candidate_on_the_whole_image():
    from perfcap.cameras import Camera
    from perfcap.register.search import BatchScore, SearchView
    from perfcap.synth import look_at

    rng = np.random.default_rng(3)
    K = np.array([[300.0, 0.0, 79.5], [0.0, 300.0, 59.5], [0.0, 0.0, 1.0]])
    cameras = [
        Camera("front", 160, 120, K, np.eye(3), np.zeros(3)),
        Camera(
            "side",
            160,
            120,
            K,
            *look_at(np.array([3.0, 0.2, 3.0]), np.array([0, 0, 3.0]), np.array([0, -1.0, 0])),
        ),
    ]
    rows, cols = np.mgrid[:120, :160]
    masks = [
        (rows - 60) ** 2 + (cols - 80) ** 2 < 30**2,
        (abs(rows - 55) < 40) & (abs(cols - 90) < 12),
    ]
    views = [SearchView(c, m, int(m.sum()), 0.01) for c, m in zip(cameras, masks, strict=True)]
    base = rng.normal([0, 0, 3], [0.15, 0.3, 0.1], (300, 3))
    # Limb-like candidates near the body, one off to the side past the images' edges, one
    # far off every image, and one reaching behind the side camera.
    centres = rng.normal([0, 0, 3], [0.3, 0.3, 0.1], (12, 3))
    centres[3] = [0.9, 0.0, 3.0]
    centres[5] = [50.0, 50.0, 3.0]
    candidates = centres[:, None] + rng.normal(0, 0.08, (12, 60, 3))
    candidates[7, :20] = [4.0, 0.2, 3.0] + rng.normal(0, 0.3, (20, 3))
    grown = [m.copy() for m in masks]
    for g, m in zip(grown, masks, strict=True):  # the 2x2 stamp's reach, up and left
        g[:-1] |= m[1:]
        g[:, :-1] |= m[:, 1:]
        g[:-1, :-1] |= m[1:, 1:]

    def expected(candidates: np.ndarray) -> np.ndarray:
        out = np.zeros(len(candidates))
        for c, points in enumerate(candidates):
            for camera, mask in zip(cameras, grown, strict=True):
                drawn = stamped(camera, np.vstack([base, points]))
                out[c] += np.count_nonzero(drawn ^ mask) / mask.sum() / len(cameras)
        return out

    batch = BatchScore(views, base, reach=100.0)  # a crop of the whole image
    got = batch.scores(candidates, chunk=5)
    np.testing.assert_allclose(got, expected(candidates), rtol=0, atol=1e-12)
    assert len(set(np.round(got, 9))) > 8  # the candidates are told apart
    # The candidate off every image scores what the body alone does.
    alone = batch.scores(candidates[5:6] + 100.0)
    assert got[5] == pytest.approx(alone[0], abs=1e-12)
    # A limb's few candidates, drawn over a small part of the image: the body elsewhere
    # counts as well.
    limb = base[0] + rng.normal(0, 0.03, (4, 40, 3))
    np.testing.assert_allclose(batch.scores(limb), expected(limb), rtol=0, atol=1e-12)


def test_state_from_joints_gives_back_a_rigid_motion_and_a_pose():
    from perfcap.motion import axis_angle_matrix

    body = R.shape_subject(Shape())
    turn = axis_angle_matrix(np.array([0.3, 1.0, 0.2]), 1.1)
    moved = body.joints @ turn.T + [0.2, -0.1, 0.3]
    state = R.state_from_joints(body.joints, moved)
    vertices, joints = pose(body, state)
    np.testing.assert_allclose(joints, moved, atol=1e-9)
    np.testing.assert_allclose(vertices, body.vertices @ turn.T + [0.2, -0.1, 0.3], atol=1e-9)


def test_canonical_subject_is_a_rotation_and_poses_back():
    from perfcap.motion import axis_angle_matrix

    body = R.shape_subject(Shape())
    turn = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), -np.pi / 2)  # +Z up becomes +X up
    world_v, world_j = body.vertices @ turn.T, body.joints @ turn.T
    subject, rotation, origin = R.canonical_subject(world_v, body.faces, body.weights, world_j)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    # Canonical: the neck straight above the pelvis, the left hip on +X.
    up = subject.joints[J["neck"]] - subject.joints[J["pelvis"]]
    assert up[2] > 0.99 * np.linalg.norm(up)
    assert subject.joints[J["hip_l"], 0] > 0
    state = R.state_from_joints(subject.joints, world_j)
    np.testing.assert_allclose(pose(subject, state)[0], world_v, atol=1e-9)


def test_limit_violations_tell_a_kick_from_a_leg_thrown_backwards():
    body = R.shape_subject(Shape())
    rest = rest_articulated_state()
    assert np.all(limit_violations(rest, body.joints) == 0.0)
    forward = set_direction(rest, body.joints, J["hip_r"], J["knee_r"], [0, -1.0, -0.2])
    assert np.sum(limit_violations(forward, body.joints)) == 0.0  # a kick
    backward = set_direction(rest, body.joints, J["hip_r"], J["knee_r"], [0, 1.0, -0.2])
    assert np.sum(limit_violations(backward, body.joints)) > 0.3


def test_the_late_hull_term_holds_only_vertices_outside_the_hull():
    """The hull contains the subject: late in the fit only a vertex beyond it is pulled
    back, and a body inside it is not pulled out into its phantom volume."""
    from types import SimpleNamespace

    import trimesh

    from perfcap.register.fit import hull_term

    hull = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    obs = SimpleNamespace(
        hull_points=np.asarray(hull.vertices), hull_normals=np.asarray(hull.vertex_normals)
    )
    body = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    for scale, outside in (([0.9, 0.9, 0.9], 0), ([1.2, 1.0, 0.8], None)):
        v = np.asarray(body.vertices) * scale
        normals = v / np.linalg.norm(v, axis=1, keepdims=True)
        both = hull_term(obs, v, normals, 1.0, 0.5)
        late = hull_term(obs, v, normals, 1.0, 0.5, outside_only=True)
        assert len(both[0]) > 0.9 * len(obs.hull_points)
        keep = both[1] > 0
        for a, b in zip(late, (x[keep] for x in both), strict=True):
            np.testing.assert_array_equal(a, b)
        # Point-to-plane on a sphere: s > 0 only for a vertex outside it.
        assert np.all(np.linalg.norm(v[late[0]], axis=1) > 0.5)
        if outside == 0:
            assert len(late[0]) == 0  # a body inside the hull is left alone
        else:
            assert 0 < len(late[0]) < len(both[0])
            np.testing.assert_allclose(late[3], 1.0 / len(obs.hull_points))  # still a mean


def test_the_shape_prior_weighs_the_silhouettes_unexplained_spread_per_view():
    from perfcap.register.fit import data_shape_prior

    terms = {"outside": 3e-6, "uncovered": 1e-6, "hull": 1.0, "floor": 1.0}
    # 16 independent pieces of contour per view; the hull and floor are no silhouette.
    assert data_shape_prior(terms, 8, 4e-6) == pytest.approx(4e-6 / 128)
    assert data_shape_prior(terms, 4, 4e-6) == pytest.approx(4e-6 / 64)  # fewer: stronger
    assert data_shape_prior({"outside": 1e-3, "uncovered": 0.0}, 4, 4e-6) == 4e-6  # capped


def test_the_priors_depend_on_no_pose_unknown_outside_prior_columns():
    """Forward differences of the twist and limit priors over all 48 unknowns, at random
    poses with limits violated: the columns the fit skips are zero."""
    from perfcap.articulated import ArticulatedState, apply_update
    from perfcap.register.fit import PRIOR_COLUMNS, prior_residuals
    from perfcap.register.subject import shape_subject
    from perfcap.rotations import exp_so3

    subject = shape_subject(Shape())
    options = R.RegisterOptions()
    rng = np.random.default_rng(5)
    skipped = np.setdiff1d(np.arange(48), PRIOR_COLUMNS)
    assert len(skipped) == 21  # root (6), head (3), wrists and ankles (12)
    largest = np.zeros(48)
    for _ in range(6):
        local = exp_so3(rng.normal(0.0, 1.0, (15, 3)))
        state = ArticulatedState(local, rng.normal(0.0, 0.5, 3))
        base = prior_residuals(state, np.zeros(0), subject.joints, options, False)
        assert np.count_nonzero(base) >= 8  # the twists, and limits when violated
        columns = []
        for k in range(48):
            step = np.zeros(48)
            step[k] = 1e-6
            moved = apply_update(state, step, subject.joints)
            columns.append(prior_residuals(moved, np.zeros(0), subject.joints, options, False))
        jac = (np.array(columns).T - base[:, None]) / 1e-6
        assert np.abs(jac[:, skipped]).max() < 1e-6
        largest = np.maximum(largest, np.abs(jac).max(axis=0))
    assert largest[PRIOR_COLUMNS].min() > 1e-4  # each one counts in some pose


def test_later_frames_are_every_stride_th_of_the_dataset_after_the_registered_one():
    assert R.later_frames(list(range(20)), 0, 7, 3) == [3, 6, 9, 12, 15, 18]
    assert R.later_frames(list(range(20)), 4, 3, 5) == [9, 14]
    assert R.later_frames(list(range(8)), 2, 7, 3) == [5]  # as many as the dataset has
    assert R.later_frames([10, 12, 14, 16, 18], 12, 3, 2) == [16]  # by position, not number
    assert R.later_frames(list(range(20)), 0, 1, 3) == []  # the registered frame alone


def test_hinge_angles_measure_only_a_knee_or_elbow_turning_sideways():
    """A knee or elbow flexing about the plane its limb bends in, or twisting about its
    lower bone, is on its hinge; turning about the third axis is not. The synthetic
    clips, whose generator bends every knee and elbow about a hinge of its own (from the
    body's forward axis), stay on these hinges."""
    from perfcap.articulated import ArticulatedState
    from perfcap.motion import axis_angle_matrix
    from perfcap.register.fit import hinge_angles
    from perfcap.register.subject import FORWARD, LIMBS

    body = R.shape_subject(Shape())
    for k, (upper, middle, end) in enumerate(LIMBS):
        u = body.joints[J[middle]] - body.joints[J[upper]]
        f = body.joints[J[end]] - body.joints[J[middle]]
        # The arms are bent at rest: their plane is their own; the legs are straight.
        flexion = np.cross(u, f) if upper.startswith("shoulder") else np.cross(u, FORWARD)
        flexion /= np.linalg.norm(flexion)
        sideways = np.cross(flexion, f / np.linalg.norm(f))
        for axis, angle, expected in ((flexion, 1.2, 0.0), (f, 0.8, 0.0), (sideways, 0.3, 0.3)):
            local = np.tile(np.eye(3), (15, 1, 1))
            local[J[middle]] = axis_angle_matrix(axis / np.linalg.norm(axis), angle)
            off = hinge_angles(ArticulatedState(local, np.zeros(3)), body.joints)
            assert abs(off[k]) == pytest.approx(expected, abs=1e-9)
            assert np.delete(off, k) == pytest.approx(0.0, abs=1e-12)
    for motion in ("arms_cross", "squat", "walk", "kick"):
        clip = make_motion(motion, body.joints, 90)
        for local in clip.local_rotations[::5]:
            off = hinge_angles(ArticulatedState(local, np.zeros(3)), body.joints)
            assert np.abs(off).max() < np.deg2rad(3.0), motion  # measured at most 1.2 degrees


def test_prior_axes_are_each_skeletons_own():
    """The priors' axes, kept per rest skeleton, are those computed from it afresh: a
    second body (another shape) gets its own, and the kept arrays cannot be changed."""
    from perfcap.register.fit import _twist_axes, hinge_axes, prior_axes

    for shape in (Shape(), Shape(gender=1.0, upper_arm=1.2, shin=0.8, stature=1.9)):
        rest = R.shape_subject(shape).joints
        kept = prior_axes(rest)
        assert kept is prior_axes(rest.copy())
        for got, fresh in zip(kept, (*_twist_axes(rest), *hinge_axes(rest)), strict=True):
            np.testing.assert_array_equal(got, fresh)
            assert not got.flags.writeable
    assert not np.allclose(prior_axes(rest)[3], prior_axes(R.shape_subject(Shape()).joints)[3])


def test_aim_limb_points_the_bones_and_keeps_the_knees_and_elbows_on_their_hinges():
    """Bones pointed exactly, the middle joint only flexing; on the crossed-arms clip's
    directions the arms take the generator's roll (its hinges come from the body's
    forward axis, these from the rest arm's plane), so the posed surface is the clip's."""
    from perfcap.articulated import ArticulatedState
    from perfcap.motion import axis_angle_matrix
    from perfcap.register.fit import hinge_angles, twist_angles
    from perfcap.register.subject import LIMBS, aim_limb
    from perfcap.synth import make_sequence

    body = R.shape_subject(Shape())
    rng = np.random.default_rng(3)
    for chain in LIMBS:
        a, b, c = (J[n] for n in chain)
        for _ in range(5):
            upper = rng.normal(size=3)
            axis = np.cross(upper, rng.normal(size=3))
            bend = rng.uniform(np.deg2rad(30.0), np.deg2rad(140.0))
            lower = axis_angle_matrix(axis / np.linalg.norm(axis), bend) @ upper
            state = aim_limb(rest_articulated_state(), body.joints, chain, upper, lower)
            _, joints = pose(body, state)
            for x, y, d in ((a, b, upper), (b, c, lower)):
                bone = joints[y] - joints[x]
                assert bone / np.linalg.norm(bone) == pytest.approx(d / np.linalg.norm(d))
            assert np.abs(hinge_angles(state, body.joints)).max() < 1e-9
            # A knee turns about its hinge, and the rest shin is a few degrees off the
            # hinge's plane: that much of its flexion shows as a twist about the shin.
            twist = twist_angles(state, body.joints)[2 * LIMBS.index(chain) + 1]
            assert abs(twist) < (0.04 if chain[0].startswith("hip") else 1e-9)
    p = section_defaults("synth")
    p.update(frames=1, motion="arms_cross", start=45)
    seq = make_sequence(p)
    body = R.shape_subject(seq.shape)
    state = rest_articulated_state()
    local = state.local_rotations
    local[J["neck"]] = seq.rotations[0, J["pelvis"]].T @ seq.rotations[0, J["neck"]]
    local[J["pelvis"]] = seq.rotations[0, J["pelvis"]]
    state = ArticulatedState(local, seq.joints[0, 0] - body.joints[0])
    for chain in LIMBS[2:]:
        a, b, c = (J[n] for n in chain)
        t = seq.joints[0]
        state = aim_limb(state, body.joints, chain, t[b] - t[a], t[c] - t[b])
    true_vertices = seq.vertices(0, body)
    arms = np.isin(body.weights.argmax(axis=1), [J["elbow_l"], J["elbow_r"]])
    error = np.linalg.norm(pose(body, state)[0][arms] - true_vertices[arms], axis=1)
    assert 1000 * np.percentile(error, 95) < 3.0  # measured 1.1 mm; 30 mm by smallest rotations


def test_a_deep_squat_is_within_the_knee_limit_and_a_knee_bent_forward_is_not():
    """In a squat the torso pitches forward, so in its frame the thigh points forward and
    a little up while the shin hangs down: the knee bends toward the back of the thigh
    (the synthetic squat's first frame measured 0.55 beyond the limit when the knee's
    front was taken from the forward axis)."""
    from perfcap.register.search import plausible_lower

    body = R.shape_subject(Shape())
    thigh, shin = np.array([0.11, -0.97, 0.21]), np.array([0.1, 0.04, -0.99])
    wrong = np.array([0.0, -0.3, 0.95])  # the shin up the thigh's front
    state = set_direction(rest_articulated_state(), body.joints, J["hip_l"], J["knee_l"], thigh)
    squat = set_direction(state, body.joints, J["knee_l"], J["ankle_l"], shin)
    assert np.sum(limit_violations(squat, body.joints)) == 0.0
    bent_forward = set_direction(state, body.joints, J["knee_l"], J["ankle_l"], wrong)
    assert np.sum(limit_violations(bent_forward, body.joints)) > 0.5
    shins = np.array([shin, wrong])
    shins /= np.linalg.norm(shins, axis=1, keepdims=True)
    allowed = plausible_lower(thigh / np.linalg.norm(thigh), shins, True)
    assert allowed.tolist() == [True, False]


def test_unpose_inverts_the_skinning():
    body = R.shape_subject(Shape(stature=1.8))
    rng = np.random.default_rng(1)
    state = rest_articulated_state()
    for j in (3, 4, 9, 10):
        state = set_direction(state, body.joints, j, j + 1, rng.normal(size=3))
    posed, _ = pose(body, state)
    rest, _ = R.unpose(body, state, posed)
    np.testing.assert_allclose(rest, body.vertices, atol=1e-9)


@pytest.mark.slow
def test_the_refinement_leaves_out_what_one_camera_alone_sees(tmp_path):
    """The true surface of a walk seen by 4 views with blobs and holes, refined toward
    the silhouettes as observed, grows the blobs into the body; toward the consistent
    ones (:func:`perfcap.silhouette.hull_consistent`) it stays near the truth. The
    registration's refinement takes the consistent ones; its search and fit keep the
    observed silhouettes, so the pose is the same either way."""
    from perfcap.hull import winding
    from perfcap.refinement import refine_surface
    from perfcap.register.subject import observe

    noise = {"blobs": 3, "blob_radius_px": 10.0, "holes": 3, "hole_radius_px": 6.0}
    path = synth(
        tmp_path / "noisy", shape=WOMAN, rig="humaneva", motion="walk", start=12, noise=noise
    )
    ds = open_dataset(path)
    masks = frame_masks(ds, 0)
    hull = carve_hull(ds.cameras, masks, frame=0)
    args = (hull.vertices, hull.faces, hull.normals, ds.up, hull.voxel_size, 0, 0)
    obs = observe(ds.cameras, masks, *args, True)
    plain = observe(ds.cameras, masks, *args)
    assert plain.refine_fields is plain.fields
    for a, b in zip(obs.fields, plain.fields, strict=True):
        np.testing.assert_array_equal(a.channels, b.channels)
    tv, tf, _ = read_mesh(ds.groundtruth_mesh_path(0))
    o = R.RegisterOptions()
    errors = {}
    for name, fields in (("observed", obs.fields), ("consistent", obs.refine_fields)):
        refined = refine_surface(
            tv,
            tf,
            fields,
            o.refine_iterations,
            o.smoothness,
            o.silhouette_px,
            o.gate,
            sign=winding(tv, tf),
        )
        errors[name] = 1000 * surface_error(refined, tv, tf)[0]
    print(errors)
    # Measured: 2.93 mm toward the observed silhouettes (vertices moved up to 20 cm into
    # the blobs), 1.15 mm toward the consistent ones.
    assert errors["observed"] > 2.0
    assert errors["consistent"] < 2.3
    assert errors["consistent"] < 0.6 * errors["observed"]
    # The registration's own refinement takes them (register.consistent_silhouettes):
    # the same pose, measured surface 3.60 against 4.64 mm, overlap with the observed
    # silhouettes 5.06 against 6.83%.
    on, joint_on, surface_on = register(path)
    off, joint_off, surface_off = register(path, consistent_silhouettes=False)
    print(joint_on, surface_on, on.mean_overlap, surface_off, off.mean_overlap)
    assert joint_on == pytest.approx(joint_off, abs=1e-6)
    assert surface_on < 0.9 * surface_off
    assert on.mean_overlap < 0.9 * off.mean_overlap


def test_the_registered_surface_is_refined_toward_each_frame_in_its_own_pose():
    """The average 1.8 m body refined toward a heavier, more muscular one's silhouettes
    (8 views, 320x240) in two poses: with the registered frame alone it is
    refine_surface of that frame's posed surface, to the byte; with both frames the one
    displacement, skinned into the second pose, also fits the second frame. Measured
    surface error, first frame / second frame: unrefined 6.37 / 6.52 mm, the first
    frame alone 2.65 / 3.43, both 2.69 / 2.57."""
    from perfcap.hull import winding
    from perfcap.refinement import refine_surface
    from perfcap.render import render_silhouette
    from perfcap.silhouette import distance_fields
    from perfcap.synth import make_rig

    model = R.shape_subject(Shape(stature=1.8))
    truth = R.shape_subject(Shape(stature=1.8, weight=0.85, muscle=0.7, gender=0.8))
    rng = np.random.default_rng(3)
    states = []
    for _ in range(2):
        state = rest_articulated_state()
        for j in (3, 4, 9, 10):
            state = set_direction(state, model.joints, j, j + 1, rng.normal(size=3))
        states.append(state)
    filmed = [pose(truth, s)[0] for s in states]
    cameras = make_rig("ring", 8, 3.5, [1.0, 2.2], 320, 240, np.vstack(filmed))
    fields = [
        distance_fields(cameras, [render_silhouette(c, v, truth.faces) for c in cameras])
        for v in filmed
    ]
    options = R.RegisterOptions()
    alone = R.refine_registered_surface(model, states[:1], fields[:1], options)
    start = pose(model, states[0])[0]
    own = refine_surface(start, model.faces, fields[0], 4, 4.0, sign=winding(start, model.faces))
    np.testing.assert_array_equal(alone, own)
    both = R.refine_registered_surface(model, states, fields, options)

    def errors(vertices):
        rest, _ = R.unpose(model, states[0], vertices)
        second = pose(R.Subject(rest, model.faces, model.weights, model.joints), states[1])[0]
        return [
            1000 * surface_error(v, f, truth.faces)[0]
            for v, f in zip((vertices, second), filmed, strict=True)
        ]

    unrefined, (a0, a1), (b0, b1) = errors(start), errors(alone), errors(both)
    assert min(unrefined) > 5.0
    assert a0 < 0.6 * unrefined[0] and b0 < 0.6 * unrefined[0], (unrefined, a0, b0)
    assert b1 < 0.9 * a1 and b1 < 4.0, (a1, b1)


def test_the_closed_bodys_silhouette_terms_need_only_its_camera_facing_triangles():
    """The fit draws only the triangles facing each camera (the body is closed and wound
    outward, however posed): for forearms pushed through the chest and a thigh through
    the other, against another body's silhouettes, the two-sided terms are the same
    arrays as with every triangle drawn."""
    from perfcap.articulated import vertex_normals
    from perfcap.hull import winding
    from perfcap.render import render_silhouette
    from perfcap.silhouette import contour_terms, distance_fields
    from perfcap.synth import make_rig

    body = R.shape_subject(Shape(stature=1.75))
    other = R.shape_subject(Shape(stature=1.75, weight=0.8))
    state = rest_articulated_state()
    for a, b, d in (
        ("elbow_l", "wrist_l", (-1.0, -0.2, 0.0)),
        ("elbow_r", "wrist_r", (1.0, -0.2, 0.0)),
        ("hip_l", "knee_l", (-0.5, -0.3, -1.0)),
    ):
        state = set_direction(state, body.joints, J[a], J[b], np.array(d))
    posed = pose(body, state)[0]
    assert winding(posed, body.faces) == 1
    cameras = make_rig("ring", 8, 3.5, [1.0, 2.2], 320, 240, posed)
    seen = pose(other, state)[0]
    fields = distance_fields(cameras, [render_silhouette(c, seen, other.faces) for c in cameras])
    normals = vertex_normals(posed, body.faces)
    every = contour_terms(fields, posed, normals, body.faces, 2.0, 30.0, 0.5, 0)
    facing = contour_terms(fields, posed, normals, body.faces, 2.0, 30.0, 0.5, 1)
    assert [name for name, _ in every] == [name for name, _ in facing]
    assert all(len(terms[0]) > 100 for _, terms in every)
    for (_, a), (_, b) in zip(every, facing, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)


# --------------------------------------------------------------------------- bars


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "shape", "changes", "joint_bound"),
    [
        # A 1.56 m woman mid-jump, arms above her head (measured 2.3 mm; 3.6 before the arm radii).
        ("jacks", WOMAN, {"motion": "jumping_jacks", "start": 20}, 8.0),
        # A 1.93 m man on one leg, the other knee up (measured 2.8 mm).
        ("kick", MAN, {"motion": "kick", "start": 25}, 8.0),
        # The same man, forearms crossed in front of the chest (measured 2.3 mm; 5.1 mm
        # with the upper arms' roll held at zero, 50-78 mm while a hand counted in its
        # forearm's girth made the crossing an interpenetration).
        ("crossed", MAN, {"motion": "arms_cross", "start": 45}, 6.0),
    ],
)
def test_registration_bars_on_8_clean_views(tmp_path, name, shape, changes, joint_bound):
    reg, joint_mm, surface_mm = register(synth(tmp_path / name, shape=shape, **changes))
    # Measured: surface 1.02 / 1.28 / 1.8 mm, overlap 1.35 / 1.14 / 1.02 %; the bars
    # are 30 mm, 10 mm and 3 %.
    assert joint_mm < joint_bound
    assert surface_mm < 3.5
    assert reg.mean_overlap < 3.0
    assert reg.shape.stature == pytest.approx(shape["stature"], abs=0.008)  # 2-3 mm off


@pytest.mark.slow
def test_a_fit_started_at_the_true_crossed_arms_stays_there(tmp_path):
    """Crossed arms roll each upper arm 50-65 degrees about itself. Started at the true
    pose and shape, the pose and shape fit keeps them: with the upper arms' roll held to
    zero (the full twist prior) it swung the forearms off their elbow hinges instead and
    lengthened them to fill the silhouettes (numbers above)."""
    from perfcap.register.subject import observe
    from perfcap.synth import make_sequence

    changes = {"motion": "arms_cross", "start": 45}
    ds = open_dataset(synth(tmp_path / "crossed", shape=MAN, **changes))
    p = section_defaults("synth")
    p.update(frames=1, shape=MAN, **changes)
    seq = make_sequence(p)
    truth = seq.state(0)
    masks = frame_masks(ds, 0)
    hull = carve_hull(ds.cameras, masks, frame=0)
    obs = observe(
        ds.cameras, masks, hull.vertices, hull.faces, hull.normals, ds.up, hull.voxel_size, 0
    )
    subject = shape_subject(Shape.from_dict(MAN))
    np.testing.assert_allclose(pose(subject, truth)[1], seq.joints[0], atol=1e-9)
    fit = R.fit_pose_shape(subject, truth, obs, R.RegisterOptions())
    joint_mm = 1000 * joint_error(fit.joints, seq.joints[0])
    print(f"from the truth: {joint_mm:.1f} mm, forearm {fit.subject.shape.forearm:.3f}")
    assert joint_mm < JOINT_FROM_TRUTH_MM
    assert fit.subject.shape.forearm == pytest.approx(1.0, abs=FOREARM_FROM_TRUTH)


@pytest.mark.slow
def test_registration_of_a_dressed_subject_in_a_y_up_world_through_a_lens(tmp_path):
    """A skirt to the ankles (the surface between the legs belongs to no leg), +Y up,
    barrel distortion, turned 40 degrees, walking."""
    path = synth(
        tmp_path / "dressed",
        shape={**WOMAN, "stature": 1.7},
        clothing=["skirt", "hair"],
        up="+y",
        distortion=[-0.2, 0.05, 5e-4, -5e-4, 0.0],
        heading=40.0,
        motion="walk",
        start=12,
    )
    reg, joint_mm, surface_mm = register(path)
    # Measured: joint 23.0 mm (43.5 when the late hull term still pulled the body out
    # into the skirt: the legs inside it are what nothing shows), surface 5.7 mm, overlap
    # 7.0 % (5.1 % then: the four refinement passes do not reach all of the skirt); the
    # clean bare bodies: 1-5 mm, 1-1.5 mm, 1-1.6 %.
    assert joint_mm < 50.0
    assert surface_mm < 12.0
    assert reg.mean_overlap < 10.0
    assert reg.shape.stature == pytest.approx(1.7, abs=0.15)  # measured 1.765 m


# --------------------------------------------------------------------------- errors


def _sphere_views(tmp_path, radius: float, views: int):
    import trimesh

    from perfcap.render import render_silhouette
    from perfcap.synth import make_rig

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    v = np.asarray(sphere.vertices) + [0, 0, 1.0]
    volume = np.array([[-1.0, -1.0, 0.0], [1.0, 1.0, 2.0]])
    cams = make_rig("ring", views, 4.0, [1.0], 320, 240, volume)
    masks = [render_silhouette(c, v, np.asarray(sphere.faces)) for c in cams]
    return cams, masks


def test_too_few_views_and_a_hull_too_small_are_named_errors(tmp_path):
    cams, masks = _sphere_views(tmp_path, 0.2, 4)
    hull = carve_hull(cams, masks, frame=7)
    args = (hull.vertices, hull.faces, hull.normals, "+z", hull.voxel_size, 7)
    with pytest.raises(InputError, match=r"^register: frame 7: hull too small for a person"):
        R.register_frame(cams, masks, *args)
    empty = [m if k < 2 else np.zeros_like(m) for k, m in enumerate(masks)]
    with pytest.raises(InputError, match=r"^register: frame 7: only 2 views see the subject"):
        R.register_frame(cams, empty, *args)
    with pytest.raises(InputError, match=r"^register: frame 7: unknown up axis 'up'"):
        R.register_frame(cams, masks, *args[:3], "up", *args[4:])


def _box_views(frame: int):
    """Six views of a 1.7 m tall, 0.6 m wide box: the size of a person, and no pose
    explains it."""
    import trimesh

    from perfcap.render import render_silhouette
    from perfcap.synth import make_rig

    box = trimesh.creation.box(extents=[0.6, 0.6, 1.7])
    v = np.asarray(box.vertices) + [0, 0, 0.85]
    cams = make_rig("ring", 6, 4.0, [1.0, 2.0], 320, 240, v)
    masks = [render_silhouette(c, v, np.asarray(box.faces)) for c in cams]
    return cams, masks, carve_hull(cams, masks, frame=frame)


def test_no_plausible_fit_is_a_named_error(tmp_path):
    cams, masks, hull = _box_views(3)
    with pytest.raises(InputError, match=r"^register: frame 3: no plausible fit \(mean"):
        R.register_frame(
            cams,
            masks,
            hull.vertices,
            hull.faces,
            hull.normals,
            "+z",
            hull.voxel_size,
            3,
            R.RegisterOptions(max_overlap=8.0, hypotheses=1, fits=1),
        )


@pytest.mark.slow
def test_tracking_from_the_registered_model_is_nearly_as_good_as_from_the_true_one(tmp_path):
    from perfcap.hull import write_hull
    from perfcap.pipeline import track_sequence
    from perfcap.stages import run_register

    path = synth(tmp_path / "track", frames=10, shape=MAN, motion="kick", start=25)
    ds = open_dataset(path)
    params = section_defaults("register")
    later = R.later_frames(ds.frames, 0, params["shape_frames"], params["shape_stride"])
    assert later == [3, 6, 9]
    hulls = {}
    for k in [0, *later]:
        hulls[k] = tmp_path / f"hull{k}.ply"
        write_hull(hulls[k], carve_hull(ds.cameras, frame_masks(ds, k), frame=k))
    model = tmp_path / "registered"
    info = run_register({"path": str(path)}, 0, hulls.pop(0), params, model, later_hulls=hulls)
    # The kick's knee and arms bend over these frames: the shape is fitted to all four.
    assert info["shape_frames"] == [0, 3, 6, 9]
    truth = ds.groundtruth_joints()[1]

    def mean_error(model_dir):
        errors = [
            1000 * joint_error(o.fit.state.joints, truth[o.frame])
            for o in track_sequence(ds, model_dir=model_dir)
        ]
        return float(np.mean(errors))

    # The dataset has no model of its own: the true one is the synthetic body's.
    from perfcap.dataset import write_model
    from perfcap.shape import shaped_body
    from perfcap.synth import make_sequence

    p = section_defaults("synth")
    p.update(frames=10, shape=MAN, motion="kick", start=25)
    seq = make_sequence(p)
    body = shaped_body(seq.shape, "track")
    write_model(tmp_path / "true", seq.vertices(0, body), body.faces, seq.joints[0], body.weights)
    registered, true = mean_error(model), mean_error(tmp_path / "true")
    _a_lost_later_pose_ends_the_chain(ds, info, model)
    print(f"tracked from the registered model {registered:.1f} mm, from the true one {true:.1f} mm")
    assert true < TRUE_TRACK_BOUND_MM
    assert registered < REGISTERED_TRACK_BOUND_MM


def _a_lost_later_pose_ends_the_chain(ds, info: dict, model: Path) -> None:
    """A later frame whose carried pose fits much worse than the registered frame (here a
    box) ends the frames the shape is fitted to, and the frames after it are not used."""
    from perfcap.articulated import ArticulatedState
    from perfcap.register.fit import PoseShapeFit
    from perfcap.register.subject import shape_subject

    subject = shape_subject(Shape.from_dict(info["shape"]))
    saved = np.load(model / "subject.npz")
    state = ArticulatedState(saved["local_rotations"], saved["root_translation"])
    best = PoseShapeFit(subject, state, *pose(subject, state), 0.0, {}, 0)
    options = R.RegisterOptions()

    def observation(cams, masks, hull, frame, up="+z"):
        args = (hull.vertices, hull.faces, hull.normals, up, hull.voxel_size, frame, 0)
        return R.observe(cams, masks, *args)

    obs0, obs3 = (
        observation(
            ds.cameras, frame_masks(ds, k), carve_hull(ds.cameras, frame_masks(ds, k)), k, ds.up
        )
        for k in (0, 3)
    )
    box = observation(*_box_views(1), 1)
    fit, states, used = R.fit_over_frames(
        best, obs0, [box, obs3], options, info["mean_overlap_pct"]
    )
    assert [o.frame for o in used] == [0] and fit is best
    assert len(states) == 1 and states[0] is best.state
    _, states, used = R.fit_over_frames(best, obs0, [obs3, box], options, info["mean_overlap_pct"])
    assert [o.frame for o in used] == [0, 3] and len(states) == 2


def test_a_later_frame_too_few_views_see_ends_the_frames_refining_the_shape(tmp_path, caplog):
    """Frame 2's subject is blanked out of all views but two: frames 0-1 are observed,
    frames 2-3 are not used, and a log line names frame 2; a corrupt hull is an error
    naming its file."""
    import logging

    from perfcap.dataset import write_silhouette
    from perfcap.hull import write_hull
    from perfcap.stages import later_observations

    path = synth(tmp_path / "ds", frames=4, cameras=4)
    ds = open_dataset(path)
    hulls = {}
    for k in range(4):
        hulls[k] = tmp_path / f"hull{k}.ply"
        write_hull(hulls[k], carve_hull(ds.cameras, frame_masks(ds, k), frame=k))
    for cam in ds.cameras[2:]:
        write_silhouette(path / "silhouettes" / cam.name / "000002.png", np.zeros((480, 640)))
    with caplog.at_level(logging.INFO, logger="perfcap"):
        observed = later_observations(open_dataset(path), hulls, 0)
    assert [o.frame for o in observed] == [0, 1]
    assert "the shape is fitted to the frames before 2" in caplog.text
    assert "only 2 views see the subject" in caplog.text
    hulls[1].write_bytes(b"not a ply")
    with pytest.raises(InputError, match=rf"^{re.escape(str(hulls[1]))}"):
        later_observations(open_dataset(path), hulls, 0)
