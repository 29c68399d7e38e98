"""Loss-of-track recovery: lost frames detected and registered again (perfcap.recovery)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from perfcap import track as tr
from perfcap.cameras import Camera
from perfcap.config import section_defaults
from perfcap.dataset import frame_name, open_dataset, write_groundtruth_joints, write_silhouette
from perfcap.evaluate import joint_error
from perfcap.io import read_json, read_mesh, write_mesh
from perfcap.pipeline import track_sequence
from perfcap.recovery import is_lost, outside_fraction
from perfcap.render import render_silhouette
from perfcap.silhouette import distance_fields
from perfcap.synth import write_synthetic_dataset

JUMP_FRAME = 3
JUMP = np.array([0.4, 0.0, 0.0])


def jumped_dataset(out: Path, frames: int = 6) -> Path:
    """A walk whose subject is 40 cm further along x from frame 3 on (re-rendered)."""
    p = section_defaults("synth")
    p.update(frames=frames, motion="walk", width=640, height=480)
    write_synthetic_dataset(out, p, name="jump")
    meta = read_json(out / "dataset.json")
    cameras = [
        Camera(c["name"], c["width"], c["height"], c["K"], c["R"], c["t"], c.get("dist"))
        for c in meta["synthetic"]["cameras_true"]
    ]
    truth = np.load(out / "groundtruth" / "joints.npz")
    joints = truth["joints"].copy()
    for f in range(JUMP_FRAME, frames):
        path = out / "groundtruth" / "meshes" / f"{frame_name(f)}.ply"
        vertices, faces, _ = read_mesh(path)
        vertices = vertices + JUMP
        write_mesh(path, vertices, faces)
        joints[f] += JUMP
        for cam in cameras:
            mask = render_silhouette(cam, vertices, faces)
            write_silhouette(out / "silhouettes" / cam.name / f"{frame_name(f)}.png", mask)
    write_groundtruth_joints(out, truth["frames"], joints)
    return out


@pytest.fixture(scope="module")
def jump(tmp_path_factory) -> Path:
    return jumped_dataset(tmp_path_factory.mktemp("recovery") / "jump")


def errors(dataset, outputs) -> dict[int, tuple[str, float]]:
    truth = dataset.groundtruth_joints()[1]
    return {
        o.frame: (o.fit.status, 1000 * joint_error(o.fit.state.joints, truth[o.frame]))
        for o in outputs
    }


def test_a_sudden_40_cm_jump_is_registered_again_and_tracking_goes_on(jump):
    ds = open_dataset(jump)
    found = errors(ds, track_sequence(ds))
    status, error = found[JUMP_FRAME]
    # Measured: 1.4 mm at the jump, 2.1 mm after (the walk's usual 2-3 mm).
    assert status == "reregistered"
    assert error < 3.5
    assert all(found[f][0] == "ok" and found[f][1] < 5.5 for f in found if f != JUMP_FRAME)
    lost = errors(ds, track_sequence(ds, track_options={"recover": False, "recover_limbs": False}))
    # Without recovery the fit stays behind (measured 184-197 mm, status ok).
    assert all(lost[f][1] > 100.0 for f in lost if f >= JUMP_FRAME)


def test_a_forced_divergence_is_registered_again(jump, monkeypatch):
    ds = open_dataset(jump)
    real = tr.track_frame
    calls = []

    def diverge_on_second(pm, targets, init, opts, fields=None):
        result = real(pm, targets, init, opts, fields)
        calls.append(1)
        if len(calls) == 2:  # frame 2
            result = tr.FitResult(
                init.without_prior(), result.vertices, result.energy, 1, 0.0, "diverged"
            )
        return result

    monkeypatch.setattr(tr, "track_frame", diverge_on_second)
    found = errors(ds, track_sequence(ds, frames=[0, 1, 2]))
    assert found[2][0] == "reregistered"
    assert found[2][1] < 3.5  # as at the jump (1.4 mm)


def test_outside_fraction_and_lost_statuses():
    from perfcap.synth import make_rig

    sphere_v, sphere_f = _sphere(0.2)
    # Framed for a 2 m wide volume, so that the moved sphere stays in every image.
    volume = np.array([[-1.0, -1.0, 0.0], [1.0, 1.0, 2.0]])
    cams = make_rig("ring", 4, 4.0, [1.0], 320, 240, volume)
    masks = [render_silhouette(c, sphere_v + [0, 0, 1.0], sphere_f) for c in cams]
    fields = distance_fields(cams, masks)
    at = sphere_v + [0, 0, 1.0]
    assert outside_fraction(fields, at, 0.02) < 0.01
    assert outside_fraction(fields, at + [0.5, 0, 0], 0.02) > 0.95
    # A 1 cm shift is within the 2 cm tolerance.
    assert outside_fraction(fields, at + [0.01, 0, 0], 0.02) < 0.01
    assert is_lost("diverged", False, fields, at, 0.01)
    assert is_lost("no-targets", False, fields, at, 0.01)
    assert not is_lost("no-targets", True, fields, at, 0.01)
    assert not is_lost("ok", False, fields, at, 0.01)
    assert is_lost("ok", False, fields, at + [0.5, 0, 0], 0.01)
    # A fit inside the silhouettes is lost when the partition rejected most of the hull.
    assert is_lost("ok", False, fields, at, 0.01, rejected=0.9)
    assert not is_lost("ok", False, fields, at, 0.01, rejected=0.5)


def test_rejected_share_counts_the_distance_outliers():
    from perfcap.partition import rejected_share

    assert rejected_share({"part": np.array([0, -1, 3, -1])}) == 0.5
    assert rejected_share({"part": np.zeros(0, np.int32)}) == 0.0


def _sphere(radius: float):
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


# --- a lost limb -------------------------------------------------------------------------


def test_reach_directions_put_the_end_joint_on_the_line_to_the_target():
    from perfcap.recovery import SWIVELS, reach_directions

    root, target = np.array([0.1, 0.2, 1.4]), np.array([0.6, -0.1, 1.2])
    lengths = (0.3, 0.25)
    ends = np.array([0.5, 0.4, 0.9])  # the last beyond reach: clipped
    upper, lower = reach_directions(root, lengths, target, ends)
    assert upper.shape == lower.shape == (3 * SWIVELS, 3)
    np.testing.assert_allclose(np.linalg.norm(upper, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(lower, axis=1), 1.0, atol=1e-12)
    end = root + lengths[0] * upper + lengths[1] * lower
    axis = (target - root) / np.linalg.norm(target - root)
    along = (end - root) @ axis
    expected = np.repeat(np.minimum(ends, 0.999 * sum(lengths)), SWIVELS)
    np.testing.assert_allclose(along, expected, atol=1e-9)
    off = np.linalg.norm((end - root) - along[:, None] * axis, axis=1)
    np.testing.assert_allclose(off, 0.0, atol=1e-9)
    # The middle joints of one distance lie on a circle about the axis, evenly spread.
    middle = root + lengths[0] * upper[:SWIVELS]
    radial = (middle - root) - ((middle - root) @ axis)[:, None] * axis
    radius = np.linalg.norm(radial, axis=1)
    np.testing.assert_allclose(radius, radius[0], rtol=1e-9)
    cos = np.sum(radial[0] * radial[1]) / radius[0] ** 2
    assert np.isclose(cos, np.cos(2 * np.pi / SWIVELS))


def test_moved_limb_moves_only_what_is_skinned_to_the_moved_bones():
    from perfcap.motion import axis_angle_matrix
    from perfcap.recovery import moved_limb
    from perfcap.skeleton import JOINT_NAMES, PARENTS

    rng = np.random.default_rng(3)
    joints = rng.normal(size=(15, 3))
    elbow, child = JOINT_NAMES.index("elbow_l"), JOINT_NAMES.index("wrist_l")
    vertices = rng.normal(size=(50, 3))
    weights = np.zeros((50, 15))
    weights[:25, 0] = 1.0  # pelvis only
    weights[25:, elbow] = 0.5  # half on the elbow, half on its child
    weights[25:, child] = 0.5
    eye = np.tile(np.eye(3), (15, 1, 1))
    same, same_joints = moved_limb(weights, vertices, joints, (joints, eye), (joints, eye))
    np.testing.assert_allclose(same, vertices, atol=1e-12)
    np.testing.assert_allclose(same_joints, joints, atol=1e-12)
    turn = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), 0.7)
    glob = eye.copy()
    glob[elbow] = turn
    after = joints.copy()
    after[child] = joints[elbow] + turn @ (joints[child] - joints[elbow])
    moved, new_joints = moved_limb(weights, vertices, joints, (joints, eye), (after, glob))
    np.testing.assert_allclose(moved[:25], vertices[:25], atol=1e-12)
    # Half turned about the elbow, half carried along by the child's (unturned) move.
    by_elbow = joints[elbow] + (vertices[25:] - joints[elbow]) @ turn.T
    by_child = vertices[25:] + (after[child] - joints[child])
    np.testing.assert_allclose(moved[25:], 0.5 * by_elbow + 0.5 * by_child, atol=1e-12)
    assert PARENTS[child] == elbow
    np.testing.assert_allclose(new_joints[child], after[child], atol=1e-12)
    untouched = [j for j in range(15) if PARENTS[j] != elbow]
    np.testing.assert_allclose(new_joints[untouched], joints[untouched], atol=1e-12)


def test_unexplained_patches_are_the_hull_surface_the_fit_leaves_uncovered():
    from perfcap.hull import HullResult
    from perfcap.recovery import unexplained_patches
    from perfcap.synth import make_rig

    v, f = _sphere(0.15)
    volume = np.array([[-1.0, -1.0, 0.0], [1.0, 1.0, 2.0]])
    cams = make_rig("ring", 4, 4.0, [1.0], 320, 240, volume)
    body, arm = v + [0.0, 0.0, 1.0], v + [0.8, 0.0, 1.0]  # apart in every view
    both = np.vstack([body, arm])
    faces = np.vstack([f, f + len(v)])
    masks = [render_silhouette(c, both, faces) for c in cams]
    normals = np.vstack([v, v]) / 0.15
    hull = HullResult(both, faces, normals, (), (), False, 0.01, volume)
    patches, areas = unexplained_patches(hull, cams, masks, body, f, 0.02)
    # One patch, on the uncovered sphere only; its rim vertices in the views that see the
    # spheres apart fall on the silhouette's edge there and are hidden in the others.
    assert len(patches) == 1
    assert patches[0].min() >= len(v) and len(patches[0]) > 0.9 * len(v)
    a, b, c = (v[f[:, i]] for i in range(3))
    sphere_area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum()
    assert 0.9 * sphere_area < areas[0] <= sphere_area
    # The fit covering both explains everything.
    assert unexplained_patches(hull, cams, masks, both, faces, 0.02)[0] == []


@pytest.mark.parametrize(
    ("angle", "folded_off", "found_off", "joints_off"),
    # Measured: folded by 100 degrees the wrist is 363 mm off, found again 2.4 mm (the
    # joints 2.5 mm); by 15.5 degrees (a fist left behind, 0.0058 m^2 of the hull left
    # unexplained, 0.36% of the surface) 64 mm off, found again 2.3 mm.
    [(100.0, 200.0, 7.0, 6.0), (15.5, 40.0, 7.0, 6.0)],
)
def test_a_lost_forearm_is_found_again(jump, monkeypatch, angle, folded_off, found_off, joints_off):
    """The fit of frame 2 is given with its left forearm folded up by ``angle`` degrees (as
    a punch outrunning the tracker leaves it): the limb search finds the hanging arm in
    the silhouettes and the frame is fitted again from there."""
    from perfcap.model import model_from_dataset
    from perfcap.motion import axis_angle_matrix
    from perfcap.recovery import moved_limb, skinning_weights
    from perfcap.skeleton import JOINT_NAMES, PARENTS

    ds = open_dataset(jump)
    model = model_from_dataset(ds)
    weights = skinning_weights(model)
    elbow, wrist = JOINT_NAMES.index("elbow_l"), JOINT_NAMES.index("wrist_l")
    assert PARENTS[wrist] == elbow
    real = tr.track_frame
    calls = []

    def fold_on_second(pm, targets, init, opts, fields=None):
        result = real(pm, targets, init, opts, fields)
        calls.append(1)
        if len(calls) != 2:  # frame 2
            return result
        joints = result.state.joints
        forearm = joints[wrist] - joints[elbow]
        turn = axis_angle_matrix(np.cross(forearm, [0.0, 1.0, 0.0]), np.deg2rad(angle))
        glob = np.tile(np.eye(3), (15, 1, 1))
        glob[elbow] = turn
        after = joints.copy()
        after[wrist] = joints[elbow] + turn @ forearm
        vertices, new_joints = moved_limb(
            weights,
            result.vertices,
            joints,
            (joints, np.tile(np.eye(3), (15, 1, 1))),
            (after, glob),
        )
        from perfcap.fit import patch_transforms

        R, t = patch_transforms(model.vertices, vertices, model.vertex_patch, model.patch_centres)
        state = tr.TrackState(R, t, new_joints, prior=result.state.prior)
        return tr.FitResult(state, vertices, result.energy, result.iterations, 0.0, "ok")

    truth = ds.groundtruth_joints()[1]
    monkeypatch.setattr(tr, "track_frame", fold_on_second)
    folded = list(track_sequence(ds, frames=[0, 1, 2], track_options={"recover_limbs": False}))
    wrist_off = 1000 * np.linalg.norm(folded[-1].fit.state.joints[wrist] - truth[2][wrist])
    assert folded[-1].fit.status == "ok" and wrist_off > folded_off
    calls.clear()
    found = list(track_sequence(ds, frames=[0, 1, 2]))
    fit = found[-1].fit
    wrist_err = 1000 * np.linalg.norm(fit.state.joints[wrist] - truth[2][wrist])
    assert fit.status == "limb-recovered"
    assert fit.state.prior is None  # the next frame carries no velocity out of the correction
    assert wrist_err < found_off
    assert 1000 * joint_error(fit.state.joints, truth[2]) < joints_off


def test_limb_moves_swivel_about_the_end_turn_the_limb_or_the_lower_bone():
    """Of `limb_moves`' ten, the two swivels keep the end joint, the four whole-limb turns
    keep the bend, the four lower-bone turns keep the upper bone, each by the asked
    angle."""
    from perfcap.recovery import limb_moves

    upper = np.array([0.0, -0.2, -1.0]) / np.linalg.norm([0.0, -0.2, -1.0])
    lower = np.array([0.0, -1.0, 0.3]) / np.linalg.norm([0.0, -1.0, 0.3])
    lengths, angle = (0.28, 0.25), np.deg2rad(8.0)
    ups, los = limb_moves(upper, lower, lengths, angle)
    assert ups.shape == los.shape == (10, 3)
    np.testing.assert_allclose(np.linalg.norm(ups, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(los, axis=1), 1.0, atol=1e-12)
    end = lengths[0] * upper + lengths[1] * lower
    ends = lengths[0] * ups + lengths[1] * los
    np.testing.assert_allclose(ends[:2], [end, end], atol=1e-12)  # swivels
    axis = end / np.linalg.norm(end)
    np.testing.assert_allclose(ups[:2] @ axis, upper @ axis, atol=1e-12)
    assert np.all(ups[:2] @ upper < 1 - 1e-4)  # the elbow did move
    np.testing.assert_allclose(np.sum(ups[2:6] * los[2:6], axis=1), upper @ lower, atol=1e-12)
    np.testing.assert_allclose(ups[2:6] @ upper, np.cos(angle), atol=1e-12)
    np.testing.assert_allclose(ups[6:], np.tile(upper, (4, 1)), atol=0)
    np.testing.assert_allclose(los[6:] @ lower, np.cos(angle), atol=1e-12)
