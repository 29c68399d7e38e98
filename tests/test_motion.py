"""Tests of the procedural motion clips, the BVH reader and CMU retargeting."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path
from scipy.spatial.transform import Rotation

from perfcap.body import forward_kinematics, load_body
from perfcap.errors import InputError
from perfcap.motion import (
    Motion,
    body_frame,
    bvh_forward_kinematics,
    clip_cycles,
    list_motions,
    make_motion,
    read_bvh,
    retarget_bvh,
)
from perfcap.skeleton import JOINT_NAMES, N_JOINTS, PARENTS

J = {name: i for i, name in enumerate(JOINT_NAMES)}
FPS = 30.0
N_FRAMES = 120  # 4 s: at least one whole cycle of every clip
REQUIRED = ("rest", "walk", "jumping_jacks", "squat", "kick", "spin", "arms_cross", "bend")


def fixture_skeleton() -> np.ndarray:
    """A hand-made rest skeleton unlike MakeHuman's: taller, arms nearly straight down.

    +Z up, feet at z = 0 (ankles 8 cm up), facing -Y, the subject's left on +X.
    """
    left = {
        "shoulder": (0.19, 0.00, 1.45),
        "elbow": (0.27, 0.01, 1.16),
        "wrist": (0.33, -0.05, 0.91),
        "hip": (0.09, 0.00, 0.93),
        "knee": (0.10, -0.02, 0.51),
        "ankle": (0.11, 0.00, 0.08),
    }
    pts = {"pelvis": (0.0, 0.0, 0.95), "neck": (0.0, 0.0, 1.52), "head": (0.0, -0.01, 1.80)}
    for name, (x, y, z) in left.items():
        pts[f"{name}_l"] = (x, y, z)
        pts[f"{name}_r"] = (-x, y, z)
    return np.array([pts[n] for n in JOINT_NAMES], dtype=np.float64)


def yawed(rest: np.ndarray, degrees: float = 37.0) -> tuple[np.ndarray, np.ndarray]:
    """The skeleton turned about the vertical through the origin, and the rotation."""
    rot = Rotation.from_euler("z", degrees, degrees=True).as_matrix()
    return rest @ rot.T, rot


SKELETONS = {"fixture": fixture_skeleton, "average": lambda: load_body("average").joints}


@pytest.fixture(params=sorted(SKELETONS), scope="module")
def rest(request) -> np.ndarray:
    return SKELETONS[request.param]()


_CACHE: dict = {}


def clip(name: str, rest: np.ndarray, n: int = N_FRAMES, speed: float = 1.0) -> Motion:
    key = (name, rest.tobytes(), n, speed)
    if key not in _CACHE:
        _CACHE[key] = make_motion(name, rest, n, FPS, speed)
    return _CACHE[key]


def posed(motion: Motion, rest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return forward_kinematics(rest, motion.local_rotations, motion.root_translation)


def angles(rot: np.ndarray) -> np.ndarray:
    """Rotation angles in degrees, (...)."""
    flat = Rotation.from_matrix(rot.reshape(-1, 3, 3)).magnitude()
    return np.degrees(flat).reshape(rot.shape[:-2])


def in_body_frame(points: np.ndarray, origin: np.ndarray, rot: np.ndarray, frame) -> np.ndarray:
    """Coordinates (left, up, forward) of points relative to a posed joint's frame."""
    axes = rot @ frame.matrix  # columns: posed left, up, forward
    return np.einsum("...ji,...j->...i", axes, points - origin)


# --------------------------------------------------------------------------------------
# Procedural clips
# --------------------------------------------------------------------------------------


def test_list_motions_has_the_required_clips():
    assert set(REQUIRED) <= set(list_motions())
    static = make_motion("static", fixture_skeleton(), 3)
    assert static.name == "rest"
    assert np.allclose(static.local_rotations, np.eye(3)) and not static.root_translation.any()


def test_unknown_motion_and_bad_arguments_are_input_errors():
    with pytest.raises(InputError, match="unknown motion 'moonwalk'"):
        make_motion("moonwalk", fixture_skeleton(), 10)
    with pytest.raises(InputError, match="positive"):
        make_motion("walk", fixture_skeleton(), 0)
    with pytest.raises(InputError, match="positive"):
        make_motion("walk", fixture_skeleton(), 10, speed=-1.0)


@pytest.mark.parametrize("name", REQUIRED)
def test_clip_is_valid(name, rest):
    """Frame count, finite values, proper rotations, bone lengths, feet and joint limits."""
    m = clip(name, rest)
    assert m.n_frames == N_FRAMES and m.fps == FPS
    assert m.local_rotations.shape == (N_FRAMES, N_JOINTS, 3, 3)
    assert m.root_translation.shape == (N_FRAMES, 3)
    assert np.all(np.isfinite(m.local_rotations)) and np.all(np.isfinite(m.root_translation))
    r = m.local_rotations
    assert np.allclose(r @ np.swapaxes(r, -1, -2), np.eye(3), atol=1e-10)
    assert np.allclose(np.linalg.det(r), 1.0, atol=1e-10)

    joints, _ = posed(m, rest)
    bones = np.linalg.norm(joints[:, 1:] - joints[:, PARENTS[1:]], axis=-1)
    rest_bones = np.linalg.norm(rest[1:] - rest[PARENTS[1:]], axis=-1)
    assert np.allclose(bones, rest_bones, atol=1e-9)

    for ankle in ("ankle_l", "ankle_r"):
        assert joints[:, J[ankle], 2].min() >= rest[J[ankle], 2] - 0.01, ankle

    # Largest rotation from rest, degrees (rest is already mid-range for most joints).
    limits = {"neck": 60, "shoulder": 150, "elbow": 120, "hip": 120, "knee": 130}
    for joint, limit in limits.items():
        for full in [n for n in JOINT_NAMES if n.split("_")[0] == joint]:
            assert angles(r[:, J[full]]).max() <= limit, full
    if name not in ("walk", "spin"):  # those turn round
        assert angles(r[:, J["pelvis"]]).max() <= 90


@pytest.mark.parametrize("name", REQUIRED)
def test_knees_and_elbows_are_hinges_that_do_not_hyperextend(name, rest):
    m = clip(name, rest)
    frame = body_frame(rest)
    for side in ("l", "r"):
        for upper, mid, lower, sign in (
            ("hip", "knee", "ankle", 1),
            ("shoulder", "elbow", "wrist", -1),
        ):
            u = rest[J[f"{mid}_{side}"]] - rest[J[f"{upper}_{side}"]]
            axis = np.cross(frame.forward, u) * sign  # flexion axis (see motion._Body)
            axis /= np.linalg.norm(axis)
            rv = Rotation.from_matrix(m.local_rotations[:, J[f"{mid}_{side}"]]).as_rotvec()
            flex = rv @ axis
            assert np.allclose(rv, np.outer(flex, axis), atol=1e-9), f"{mid}_{side} not a hinge"
            v = rest[J[f"{lower}_{side}"]] - rest[J[f"{mid}_{side}"]]
            rest_bend = np.arccos(u @ v / np.linalg.norm(u) / np.linalg.norm(v))
            # Unbending by more than the rest bend would be hyperextension.
            assert flex.min() >= -rest_bend - 1e-6, f"{mid}_{side} hyperextends"


@pytest.mark.parametrize("name", REQUIRED)
def test_clip_is_a_smooth_loop(name, rest):
    """Bounded joint speed; the step last -> first is like any other step (C0 and C1)."""
    joints, _ = posed(clip(name, rest), rest)
    wrapped = np.concatenate([joints, joints[:2]])
    step = np.linalg.norm(np.diff(wrapped, axis=0), axis=-1).max(axis=-1)  # (F+1,)
    accel = np.linalg.norm(np.diff(wrapped, 2, axis=0), axis=-1).max(axis=-1)  # (F,)
    assert step.max() * FPS <= 6.0  # m/s: no joint faster than a quick kick
    # step[-2] is last -> first; accel[-2:] are the second differences across the seam.
    assert step[-2] <= 1.05 * step[:-2].max() + 1e-9
    assert accel[-2:].max() <= 1.1 * accel[:-2].max() + 1e-9


def yaw_increments(m: Motion, rest: np.ndarray) -> np.ndarray:
    """Per-frame turn (degrees) of the pelvis about up, including last -> first."""
    frame = body_frame(rest)
    _, glob = posed(m, rest)
    fwd = glob[:, J["pelvis"]] @ frame.forward
    fwd = fwd - np.outer(fwd @ frame.up, frame.up)
    nxt = np.roll(fwd, -1, axis=0)
    return np.degrees(np.arctan2(np.cross(fwd, nxt) @ frame.up, np.sum(fwd * nxt, axis=-1)))


def test_spin_turns_once_round(rest):
    n = 90  # 3 s: one turn (the natural rate is 4 s per turn)
    inc = yaw_increments(clip("spin", rest, n), rest)
    assert inc.sum() == pytest.approx(360.0, abs=1e-6)  # winds exactly once per loop
    assert inc[:-1].sum() == pytest.approx(360.0, abs=5.0)  # first -> last frame
    assert np.all(inc > 0)  # always turning the same way
    twice = yaw_increments(clip("spin", rest, n, speed=2.0), rest)
    assert twice.sum() == pytest.approx(720.0, abs=1e-6)


def test_spin_arms_move(rest):
    joints, _ = posed(clip("spin", rest, 90), rest)
    height = joints[:, J["wrist_l"], 2]
    assert height.max() - height.min() > 0.15


def test_arms_cross_in_front_of_the_chest(rest):
    m = clip("arms_cross", rest)
    joints, glob = posed(m, rest)
    frame = body_frame(rest)
    f = m.n_frames // 2  # the held crossing is centred on mid-cycle
    pel = J["pelvis"]
    local = in_body_frame(joints[f], joints[f, pel], glob[f, pel], frame)
    wl, wr, neck = local[J["wrist_l"]], local[J["wrist_r"]], local[J["neck"]]
    assert wl[0] < -0.05 and wr[0] > 0.05  # each wrist well past the midline
    assert wl[2] - neck[2] > 0.12 and wr[2] - neck[2] > 0.12  # in front of the chest
    assert local[pel, 1] < wl[1] < neck[1] and local[pel, 1] < wr[1] < neck[1]
    # Left over right: the forearms pass, they do not intersect.
    t = np.linspace(0, 1, 101)[:, None]
    a = joints[f, J["elbow_l"]] + t * (joints[f, J["wrist_l"]] - joints[f, J["elbow_l"]])
    b = joints[f, J["elbow_r"]] + t * (joints[f, J["wrist_r"]] - joints[f, J["elbow_r"]])
    assert np.linalg.norm(a[:, None] - b[None], axis=-1).min() > 0.06
    # The clip starts and ends at rest.
    assert np.allclose(joints[0], rest)


@pytest.mark.parametrize("name", ["squat", "jumping_jacks", "arms_cross", "kick", "bend", "spin"])
def test_speed_two_runs_twice_the_cycles(name, rest):
    one, two = clip(name, rest), clip(name, rest, speed=2.0)
    assert clip_cycles(name, N_FRAMES, FPS, 2.0) == 2 * clip_cycles(name, N_FRAMES, FPS)
    idx = (2 * np.arange(N_FRAMES)) % N_FRAMES
    assert np.allclose(two.local_rotations, one.local_rotations[idx], atol=1e-9)
    assert np.allclose(two.root_translation, one.root_translation[idx], atol=1e-9)


def count_lifts(height: np.ndarray, threshold: float) -> int:
    """Number of times a (looping) height signal rises through a threshold."""
    above = height > threshold
    return int(np.sum(above & ~np.roll(above, 1)))


def test_walk_speed_two_takes_twice_the_steps(rest):
    for speed in (1.0, 2.0):
        joints, _ = posed(clip("walk", rest, speed=speed), rest)
        lifts = count_lifts(joints[:, J["ankle_l"], 2] - rest[J["ankle_l"], 2], 0.03)
        assert lifts == clip_cycles("walk", N_FRAMES, FPS, speed)
    assert clip_cycles("walk", N_FRAMES, FPS, 2.0) == 2 * clip_cycles("walk", N_FRAMES, FPS)


def test_walk_stays_in_the_capture_volume_and_plants_its_feet(rest):
    joints, _ = posed(clip("walk", rest, 300), rest)
    horizontal = joints[..., :2] - rest[J["pelvis"], :2]
    assert np.linalg.norm(horizontal, axis=-1).max() < 1.05
    travelled = np.ptp(joints[:, J["pelvis"], :2], axis=0)
    assert travelled.min() > 0.5  # it does walk about
    for ankle in ("ankle_l", "ankle_r"):
        a = joints[:, J[ankle]]
        planted = a[:, 2] < rest[J[ankle], 2] + 1e-6
        assert 0.3 < planted.mean() < 0.7
        speed = np.linalg.norm(np.diff(a, axis=0), axis=-1) * FPS
        assert speed[planted[1:] & planted[:-1]].max() < 1e-6  # no foot skating


def test_clip_characteristics(rest):
    """Each clip does what its name says."""
    pel, al, ar = J["pelvis"], J["ankle_l"], J["ankle_r"]
    jj, _ = posed(clip("jumping_jacks", rest), rest)
    assert (jj[:, [al, ar], 2] - rest[[al, ar], 2]).min(axis=1).max() > 0.05  # both feet up
    assert (jj[:, J["wrist_l"], 2] - jj[:, J["head"], 2]).max() > 0.0  # hands overhead
    assert np.ptp(jj[:, al, 0] - jj[:, ar, 0]) > 0.25  # feet apart and together

    sq, _ = posed(clip("squat", rest), rest)
    assert rest[pel, 2] - sq[:, pel, 2].min() > 0.25
    assert np.abs(sq[:, [al, ar]] - rest[[al, ar]]).max() < 1e-6  # feet planted

    bend, glob = posed(clip("bend", rest), rest)
    up = body_frame(rest).up
    torso = (bend[:, J["neck"]] - bend[:, pel]) @ up / np.linalg.norm(rest[J["neck"]] - rest[pel])
    assert np.degrees(np.arccos(torso.min())) > 60
    assert np.abs(bend[:, [al, ar]] - rest[[al, ar]]).max() < 1e-6

    kick, _ = posed(clip("kick", rest), rest)
    for ankle in (al, ar):  # each leg kicks once per cycle
        assert (kick[:, ankle, 2] - rest[ankle, 2]).max() > 0.3


def test_clips_are_deterministic():
    rest = fixture_skeleton()
    for name in REQUIRED:
        a, b = make_motion(name, rest, 40), make_motion(name, rest, 40)
        assert np.array_equal(a.local_rotations, b.local_rotations)
        assert np.array_equal(a.root_translation, b.root_translation)


@pytest.mark.parametrize("name", REQUIRED)
def test_clips_follow_the_skeleton_not_the_world_axes(name):
    """A skeleton turned about the vertical gets the same movement, turned."""
    rest = fixture_skeleton()
    turned, rot = yawed(rest)
    a, _ = posed(clip(name, rest, 60), rest)
    b, _ = posed(clip(name, turned, 60), turned)
    assert np.allclose(b, a @ rot.T, atol=1e-9)


@pytest.mark.parametrize("name", REQUIRED)
def test_clips_scale_with_the_body(name):
    """A child-sized skeleton (0.6x, same floor) makes the same movement, 0.6x."""
    rest = fixture_skeleton()
    a, _ = posed(clip(name, rest, 60), rest)
    b, _ = posed(clip(name, 0.6 * rest, 60), 0.6 * rest)
    assert np.allclose(b, 0.6 * a, atol=1e-9)


def test_short_clip_is_a_slow_stretch_of_motion():
    rest = fixture_skeleton()
    for name in REQUIRED:
        joints, _ = posed(make_motion(name, rest, 5), rest)
        step = np.linalg.norm(np.diff(joints, axis=0), axis=-1).max()
        assert step * FPS < 6.0, name


def test_motion_slice_and_validation():
    m = make_motion("walk", fixture_skeleton(), 30)
    s = m.slice(10, 20, 2)
    assert s.n_frames == 5 and s.fps == FPS / 2
    assert np.array_equal(s.local_rotations, m.local_rotations[10:20:2])
    assert m.duration == pytest.approx(1.0)
    with pytest.raises(ValueError):
        Motion("x", 30.0, np.zeros((3, 14, 3, 3)), np.zeros((3, 3)))


# --------------------------------------------------------------------------------------
# BVH reading
# --------------------------------------------------------------------------------------


def write_bvh(path: Path, names, parents, offsets, channels, motion, frame_time=1 / 30) -> Path:
    """A minimal BVH writer for tests: one joint per name, End Site under each leaf."""
    children = {i: [j for j, p in enumerate(parents) if p == i] for i in range(len(names))}
    lines = ["HIERARCHY"]

    def node(i: int, depth: int) -> None:
        pad = "  " * depth
        kind = "ROOT" if parents[i] < 0 else "JOINT"
        lines.append(f"{pad}{kind} {names[i]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {' '.join(f'{v:.9f}' for v in offsets[i])}")
        lines.append(f"{pad}  CHANNELS {len(channels[i])} {' '.join(channels[i])}")
        for c in children[i]:
            node(c, depth + 1)
        if not children[i]:
            lines.extend(
                [f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET 0 0.1 0", f"{pad}  }}"]
            )
        lines.append(f"{pad}}}")

    node(0, 0)
    lines += ["MOTION", f"Frames: {len(motion)}", f"Frame Time: {frame_time:.7f}"]
    lines += [" ".join(f"{v:.9f}" for v in row) for row in np.atleast_2d(motion)]
    path.write_text("\n".join(lines) + "\n")
    return path


# Our axes (left +X, up +Z, forward -Y) -> BVH axes (left +X, up +Y, forward +Z).
TO_BVH = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
UNITS = 1 / 0.056  # BVH units per metre, like CMU
ROT = ("Zrotation", "Yrotation", "Xrotation")


def skeleton_bvh(tmp_path: Path, rest: np.ndarray, angles_deg=None, root_pos=None) -> Path:
    """Our skeleton as a BVH file (CMU-like axes and units), nodes named like our joints."""
    bvh_rest = rest @ TO_BVH.T * UNITS
    offsets = [bvh_rest[0]] + [bvh_rest[j] - bvh_rest[PARENTS[j]] for j in range(1, N_JOINTS)]
    channels = [("Xposition", "Yposition", "Zposition", *ROT)] + [ROT] * (N_JOINTS - 1)
    n = 1 if angles_deg is None else len(angles_deg)
    rot = np.zeros((n, N_JOINTS, 3)) if angles_deg is None else np.asarray(angles_deg)
    pos = np.tile(bvh_rest[0], (n, 1)) if root_pos is None else np.asarray(root_pos)
    motion = np.concatenate([pos, rot.reshape(n, -1)], axis=1)
    return write_bvh(tmp_path / "ours.bvh", JOINT_NAMES, PARENTS, offsets, channels, motion)


OWN_MAP = {name: name for name in JOINT_NAMES}


def test_read_bvh_parses_hierarchy_channels_and_end_sites(tmp_path):
    path = skeleton_bvh(tmp_path, fixture_skeleton())
    bvh = read_bvh(path)
    assert bvh.names[:3] == ("pelvis", "neck", "head") and "head_End" in bvh.names
    assert bvh.n_frames == 1 and bvh.fps == 30.0
    assert bvh.end_site.sum() == 5 and all(
        not bvh.channels[j] for j in np.flatnonzero(bvh.end_site)
    )
    assert bvh.motion.shape == (1, 6 + 3 * (N_JOINTS - 1))
    pos, rot = bvh_forward_kinematics(bvh)
    ours = [bvh.index(n) for n in JOINT_NAMES]
    assert np.allclose(pos[0, ours], fixture_skeleton() @ TO_BVH.T * UNITS, atol=1e-5)
    assert np.allclose(rot, np.eye(3))


def test_bvh_euler_order_and_positions(tmp_path):
    """Channels compose in file order (intrinsic); position channels set the offset."""
    ang = np.array([[10.0, 20.0, 30.0], [-40.0, 5.0, 70.0]])
    for order in ("XYZ", "ZXY", "YZX"):
        chans = [("Xposition", "Yposition", "Zposition", *(f"{a}rotation" for a in order)), ()]
        motion = np.concatenate([np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]), ang], axis=1)
        path = write_bvh(
            tmp_path / f"{order}.bvh",
            ["a", "b"],
            [-1, 0],
            [[0, 0, 0], [0, 1, 0]],
            [chans[0], ("Xrotation",)],
            np.concatenate([motion, np.zeros((2, 1))], axis=1),
        )
        bvh = read_bvh(path)
        pos, rot = bvh_forward_kinematics(bvh)
        expect = Rotation.from_euler(order, ang, degrees=True).as_matrix()
        manual = [
            np.linalg.multi_dot(
                [
                    Rotation.from_euler(a, v, degrees=True).as_matrix()
                    for a, v in zip(order, row, strict=True)
                ]
            )
            for row in ang
        ]
        assert np.allclose(rot[:, 0], expect) and np.allclose(rot[:, 0], manual)
        assert np.allclose(pos[:, 0], [[1, 2, 3], [4, 5, 6]])
        assert np.allclose(pos[:, 1], pos[:, 0] + expect @ [0, 1, 0])


def test_retarget_of_our_own_rest_pose_is_the_rest_pose(tmp_path, rest):
    bvh = read_bvh(skeleton_bvh(tmp_path, rest, np.zeros((3, N_JOINTS, 3)), None))
    m = retarget_bvh(bvh, rest, joint_map=OWN_MAP)
    assert m.n_frames == 3 and m.fps == 30.0
    assert np.allclose(m.local_rotations, np.eye(3), atol=1e-9)
    assert np.allclose(m.joints(rest), rest, atol=1e-9)


def test_retarget_keeps_left_and_right_and_converts_axes(tmp_path, rest):
    """BVH Zrotation of the left shoulder (about BVH forward) raises the left arm sideways."""
    angles_deg = np.zeros((2, N_JOINTS, 3))
    angles_deg[1, J["shoulder_l"], 0] = 60.0  # Zrotation comes first in ROT
    angles_deg[1, J["hip_r"], 2] = -30.0  # Xrotation -30: right thigh forwards (BVH z)
    bvh = read_bvh(skeleton_bvh(tmp_path, rest, angles_deg))
    m = retarget_bvh(bvh, rest, joint_map=OWN_MAP, recentre="none")
    frame = body_frame(rest)
    expect_sh = Rotation.from_rotvec(np.radians(60) * frame.forward).as_matrix()
    expect_hip = Rotation.from_rotvec(np.radians(-30) * frame.left).as_matrix()
    assert np.allclose(m.local_rotations[1, J["shoulder_l"]], expect_sh, atol=1e-9)
    assert np.allclose(m.local_rotations[1, J["hip_r"]], expect_hip, atol=1e-9)
    joints = m.joints(rest)[1]
    assert joints[J["wrist_l"], 0] > rest[J["wrist_l"], 0] + 0.1  # further to the left
    assert joints[J["ankle_r"]] @ frame.forward > rest[J["ankle_r"]] @ frame.forward + 0.2


def test_retarget_bridges_different_rest_poses(tmp_path):
    """A T-pose BVH at rest gives our skeleton a T-pose: arms along the left axis."""
    rest = fixture_skeleton()
    tpose = rest.copy()
    for side, sign in (("l", 1.0), ("r", -1.0)):
        sh = rest[J[f"shoulder_{side}"]]
        upper = np.linalg.norm(rest[J[f"elbow_{side}"]] - sh)
        fore = np.linalg.norm(rest[J[f"wrist_{side}"]] - rest[J[f"elbow_{side}"]])
        tpose[J[f"elbow_{side}"]] = sh + sign * upper * np.array([1.0, 0, 0])
        tpose[J[f"wrist_{side}"]] = sh + sign * (upper + fore) * np.array([1.0, 0, 0])
    bvh = read_bvh(skeleton_bvh(tmp_path, tpose, np.zeros((2, N_JOINTS, 3))))
    joints = retarget_bvh(bvh, rest, joint_map=OWN_MAP).joints(rest)
    bones = np.linalg.norm(joints[:, 1:] - joints[:, PARENTS[1:]], axis=-1)
    assert np.allclose(bones, np.linalg.norm(rest[1:] - rest[PARENTS[1:]], axis=-1))
    for side, sign in (("l", 1.0), ("r", -1.0)):
        arm = joints[:, J[f"wrist_{side}"]] - joints[:, J[f"shoulder_{side}"]]
        arm /= np.linalg.norm(arm, axis=-1, keepdims=True)
        assert np.allclose(arm, [sign, 0.0, 0.0], atol=1e-9)


def test_retarget_joint_map_errors_name_the_file_and_joint(tmp_path):
    bvh = read_bvh(skeleton_bvh(tmp_path, fixture_skeleton()))
    with pytest.raises(InputError, match=r"ours\.bvh: no node Hips for joint 'pelvis'"):
        retarget_bvh(bvh, fixture_skeleton())  # CMU names are not in this file
    with pytest.raises(InputError, match="unknown joint 'tail'"):
        retarget_bvh(bvh, fixture_skeleton(), joint_map={**OWN_MAP, "tail": "head"})


def good_bvh_text(tmp_path: Path) -> str:
    return skeleton_bvh(tmp_path, fixture_skeleton(), np.zeros((4, N_JOINTS, 3))).read_text()


def corrupt(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def assert_input_error(path: Path, match: str) -> str:
    with pytest.raises(InputError, match=match) as info:
        read_bvh(path)
    message = str(info.value)
    assert path.name in message and "\n" not in message
    return message


def test_corrupt_bvh_files_raise_input_errors_naming_the_file(tmp_path):
    text = good_bvh_text(tmp_path)
    lines = text.splitlines()
    assert_input_error(tmp_path / "nope.bvh", "not found")
    # Truncated in the middle of the frame data, and in the middle of the hierarchy.
    assert_input_error(corrupt(tmp_path, "cut.bvh", "\n".join(lines[:-2]) + "\n"), "truncated")
    half = "\n".join(lines[: len(lines) // 4])
    assert_input_error(corrupt(tmp_path, "cut_head.bvh", half), "MOTION")
    msg = assert_input_error(
        corrupt(tmp_path, "cut_row.bvh", text.rsplit(" ", 3)[0] + "\n"), "expected 48 channel"
    )
    assert "line" in msg
    # A CHANNELS line announcing more channels than it names.
    bad = text.replace("CHANNELS 3 Zrotation", "CHANNELS 4 Zrotation", 1)
    assert_input_error(corrupt(tmp_path, "chan.bvh", bad), "expected a channel name")
    bad = text.replace("CHANNELS 3 Zrotation", "CHANNELS three Zrotation", 1)
    assert_input_error(corrupt(tmp_path, "chan2.bvh", bad), "channel count")
    row = lines[-1].split()
    row[5] = "abc"
    bad = "\n".join([*lines[:-1], " ".join(row)]) + "\n"
    msg = assert_input_error(corrupt(tmp_path, "nan.bvh", bad), "non-numeric")
    assert f"line {len(lines)}" in msg
    assert_input_error(corrupt(tmp_path, "extra.bvh", text + lines[-1] + "\n"), "header says")
    bad = text.replace("OFFSET", "OFSET", 1)
    assert_input_error(corrupt(tmp_path, "offset.bvh", bad), "line 4: expected 'OFFSET'")
    assert_input_error(corrupt(tmp_path, "binary.bvh", ""), "MOTION")
    (tmp_path / "latin.bvh").write_bytes(b"\xff\xfe\x00garbage")
    assert_input_error(tmp_path / "latin.bvh", "cannot read")


# --------------------------------------------------------------------------------------
# The CMU clip
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cmu():
    return read_bvh(shared_path("cmu", "01_01.bvh"))


@pytest.fixture(scope="module")
def cmu_motion(cmu):
    return retarget_bvh(cmu, load_body("average").joints)


def test_cmu_reads(cmu):
    assert cmu.n_frames == 2752 and cmu.fps == 120.0
    assert len(cmu.names) == 38 and cmu.names[0] == "Hips"
    assert cmu.channels[0] == ("Xposition", "Yposition", "Zposition", *ROT)
    assert cmu.motion.shape == (2752, 6 + 3 * 30)
    pos, _ = bvh_forward_kinematics(cmu, (0, 10))
    assert pos.shape == (10, 38, 3)


def contacts(joints: np.ndarray, fps: float, ankle: int, threshold: float = 0.15) -> np.ndarray:
    speed = np.linalg.norm(np.gradient(joints[:, ankle], axis=0), axis=-1) * fps
    return speed < threshold


def test_cmu_feet_on_the_floor_at_contacts(cmu_motion):
    rest = load_body("average").joints
    joints = cmu_motion.joints(rest)
    for ankle in (J["ankle_l"], J["ankle_r"]):
        planted = contacts(joints, cmu_motion.fps, ankle)
        assert 0.3 < planted.mean() < 0.8
        height = joints[planted, ankle, 2] - rest[ankle, 2]
        assert np.abs(height).max() < 0.05
        assert np.abs(np.median(height)) < 0.01
    # The recorded jumps lift both feet clear (frames about 1820, 2240, 2660).
    lowest = joints[:, [J["ankle_l"], J["ankle_r"]], 2] - rest[[J["ankle_l"], J["ankle_r"]], 2]
    assert lowest.min(axis=1)[1800:1850].max() > 0.05


def test_cmu_left_is_left(cmu_motion):
    rest = load_body("average").joints
    joints, glob = forward_kinematics(rest, cmu_motion.local_rotations, cmu_motion.root_translation)
    frame = body_frame(rest)
    pel = J["pelvis"]
    local = in_body_frame(joints, joints[:, pel, None], glob[:, pel, None], frame)
    for name, sign in (("ankle_l", 1), ("ankle_r", -1), ("wrist_l", 1), ("wrist_r", -1)):
        lateral = sign * local[:, J[name], 0]
        assert np.mean(lateral > 0) > 0.99 and np.median(lateral) > 0.05, name
    # Facing: the subject walks forwards, so the pelvis velocity points along its forward.
    vel = np.gradient(joints[:, pel], axis=0) * cmu_motion.fps
    fwd = np.einsum("fij,j->fi", glob[:, pel], frame.forward)
    moving = np.linalg.norm(vel[:, :2], axis=-1) > 0.5
    assert np.mean(np.sum(vel * fwd, axis=-1)[moving] > 0) > 0.9


def test_cmu_bone_lengths_and_recentring(cmu_motion):
    rest = load_body("average").joints
    joints = cmu_motion.joints(rest)
    bones = np.linalg.norm(joints[:, 1:] - joints[:, PARENTS[1:]], axis=-1)
    assert np.allclose(bones, np.linalg.norm(rest[1:] - rest[PARENTS[1:]], axis=-1), atol=1e-9)
    r = cmu_motion.local_rotations
    assert np.allclose(r @ np.swapaxes(r, -1, -2), np.eye(3), atol=1e-9)
    assert np.allclose(joints[:, J["pelvis"], :2].mean(axis=0), 0.0, atol=1e-9)
    path = np.ptp(joints[:, J["pelvis"], :2], axis=0)
    assert 3.0 < path.max() < 4.2  # the recorded walk is about 3.7 m long


def test_cmu_sub_range_and_resampling(cmu, cmu_motion):
    rest = load_body("average").joints
    part = retarget_bvh(cmu, rest, frames=(0, 480), fps=30.0, recentre="box")
    assert part.fps == 30.0 and part.n_frames == 120
    joints = part.joints(rest)
    assert np.ptp(joints[:, J["pelvis"], :2], axis=0).max() < 2.0  # 4 s fit in the volume
    full = retarget_bvh(cmu, rest, frames=(0, 480), recentre="box")
    assert np.allclose(part.local_rotations, full.local_rotations[::4], atol=1e-6)
    assert np.allclose(part.root_translation, full.root_translation[::4], atol=1e-9)


def test_boxing_punches_are_fast_and_reach_out_from_the_guard(rest):
    """Jab, cross and hook: each fist leaves the chin and comes back, 8-16 cm per frame at
    30 fps, the arms near full reach at the punch; the feet stay planted."""
    box, _ = posed(clip("boxing", rest), rest)
    forward = body_frame(rest).forward
    for side in ("l", "r"):
        sh, wr = J[f"shoulder_{side}"], J[f"wrist_{side}"]
        reach = np.linalg.norm(box[:, wr] - box[:, sh], axis=1)
        arm = np.linalg.norm(rest[J[f"elbow_{side}"]] - rest[sh]) + np.linalg.norm(
            rest[wr] - rest[J[f"elbow_{side}"]]
        )
        assert reach.min() < 0.5 * arm and reach.max() > 0.9 * arm  # guard and punch
        ahead = (box[:, wr] - box[:, sh]) @ forward
        assert ahead.max() > 0.8 * arm  # the straight punch goes forwards
        steps = 100 * np.linalg.norm(np.diff(box[:, wr], axis=0), axis=1)
        assert 8.0 < steps.max() < 16.5
    al, ar = J["ankle_l"], J["ankle_r"]
    assert np.abs(box[:, [al, ar]] - box[:1, [al, ar]]).max() < 1e-6
