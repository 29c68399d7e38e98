"""Skeleton motion: procedural clips and BVH (CMU) import, retargeted to the 15 joints.

A :class:`Motion` holds, per frame, the local joint rotations and the root translation of
the canonical skeleton in the pose convention of :mod:`perfcap.body` (local rotations in
the world-aligned rest frame; the rest pose is all identity). Joint positions follow from
:func:`perfcap.body.forward_kinematics` with any rest skeleton.

Nothing here assumes world axes, a body size or a rest pose: the body frame (the
subject's left, up and forward) and every limb's rest direction are derived from the rest
joints, so a clip made for one build or rest pose (A-pose, T-pose, rotated in the world)
is the same movement for another. (An "up" within a few degrees of a coordinate axis is
snapped to it so that floors stay level; see :func:`body_frame`.)

Procedural clips (:func:`make_motion`, :func:`list_motions`) are smooth loops built from
a few keyframed angles, two-bone leg inverse kinematics that keeps planted feet fixed and
arm poses aimed at body-relative directions. BVH files are read by :func:`read_bvh`,
posed by :func:`bvh_forward_kinematics` and mapped to the 15 joints by
:func:`retarget_bvh`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from perfcap.body import forward_kinematics
from perfcap.errors import InputError
from perfcap.rotations import kabsch
from perfcap.skeleton import CHILDREN, JOINT_NAMES, LEAVES, N_JOINTS, PARENTS

_J = {name: i for i, name in enumerate(JOINT_NAMES)}
_SIDES = {"l": 1.0, "r": -1.0}  # sign of the subject's left axis on each side


# --------------------------------------------------------------------------------------
# The Motion container
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Motion:
    """A skeleton animation in the pose convention of :mod:`perfcap.body`.

    Attributes
    ----------
    name : str
        Clip name (e.g. ``"walk"`` or ``"01_01"``).
    fps : float
        Frames per second.
    local_rotations : (F, 15, 3, 3) float64
        Local joint rotations, canonical joint order.
    root_translation : (F, 3) float64, metres
        Displacement of the root (pelvis) from its rest position.
    """

    name: str
    fps: float
    local_rotations: np.ndarray
    root_translation: np.ndarray

    def __post_init__(self) -> None:
        rot = np.asarray(self.local_rotations, dtype=np.float64)
        root = np.asarray(self.root_translation, dtype=np.float64)
        if rot.ndim != 4 or rot.shape[1:] != (N_JOINTS, 3, 3):
            raise ValueError(f"local_rotations must be (F, {N_JOINTS}, 3, 3), got {rot.shape}")
        if root.shape != (rot.shape[0], 3):
            raise ValueError(f"root_translation must be ({rot.shape[0]}, 3), got {root.shape}")
        if not self.fps > 0:
            raise ValueError(f"fps must be positive, got {self.fps}")
        # Frozen: the validated float64 copies replace the inputs once, here.
        object.__setattr__(self, "local_rotations", rot)
        object.__setattr__(self, "root_translation", root)
        object.__setattr__(self, "fps", float(self.fps))

    @property
    def n_frames(self) -> int:
        """Number of frames F."""
        return int(self.local_rotations.shape[0])

    @property
    def duration(self) -> float:
        """Length of the clip in seconds, ``n_frames / fps``."""
        return self.n_frames / self.fps

    def slice(self, start: int = 0, stop: int | None = None, step: int = 1) -> Motion:
        """Frames ``start:stop:step`` as a new motion (fps divided by ``step``).

        Parameters
        ----------
        start, stop, step : int
            Python slice bounds over frames; ``step`` must be positive.

        Returns
        -------
        Motion
        """
        if step < 1:
            raise ValueError(f"step must be >= 1, got {step}")
        sl = slice(start, stop, step)
        return Motion(
            self.name, self.fps / step, self.local_rotations[sl], self.root_translation[sl]
        )

    def joints(self, rest_joints: np.ndarray) -> np.ndarray:
        """Posed joint positions on a rest skeleton.

        Parameters
        ----------
        rest_joints : (15, 3) float, metres

        Returns
        -------
        (F, 15, 3) float, metres
        """
        return forward_kinematics(rest_joints, self.local_rotations, self.root_translation)[0]


def slice_motion(motion: Motion, start: int = 0, stop: int | None = None, step: int = 1) -> Motion:
    """Functional form of :meth:`Motion.slice`."""
    return motion.slice(start, stop, step)


# --------------------------------------------------------------------------------------
# Rotation helpers (vectorised over leading axes)
# --------------------------------------------------------------------------------------


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def axis_angle_matrix(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices about ``axis`` by ``angle`` (right-hand rule).

    Parameters
    ----------
    axis : (..., 3) float
        Rotation axes (normalised here); broadcast against ``angle``.
    angle : (...) float, radians

    Returns
    -------
    (..., 3, 3) float
    """
    rotvec = _unit(axis) * np.asarray(angle, dtype=np.float64)[..., None]
    lead = rotvec.shape[:-1]
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(*lead, 3, 3)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking direction ``a`` to direction ``b`` (no twist about them).

    Parameters
    ----------
    a, b : (..., 3) float
        Directions (any length), broadcast together.

    Returns
    -------
    (..., 3, 3) float
    """
    a, b = np.broadcast_arrays(_unit(a), _unit(b))
    axis = np.cross(a, b)
    sin = np.linalg.norm(axis, axis=-1)
    cos = np.sum(a * b, axis=-1)
    # Antiparallel directions: any axis perpendicular to a will do.
    other = np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    fallback = np.cross(a, other)
    axis = np.where((sin < 1e-12)[..., None], fallback, axis)
    return axis_angle_matrix(axis, np.arctan2(sin, cos))


def _orthonormal_frame(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Columns (e1, e2, e3): e1 along ``a``, e2 the part of ``b`` orthogonal to ``a``."""
    e1 = _unit(a)
    e2 = _unit(b - np.sum(b * e1, axis=-1, keepdims=True) * e1)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)


def frame_alignment(a0: np.ndarray, b0: np.ndarray, a1: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Rotation taking direction ``a0`` to ``a1`` and the plane (a0, b0) to (a1, b1).

    The secondary directions fix the twist about the primary one.

    Parameters
    ----------
    a0, b0, a1, b1 : (..., 3) float
        Primary and secondary directions before and after; broadcast together.

    Returns
    -------
    (..., 3, 3) float
    """
    a0, b0, a1, b1 = np.broadcast_arrays(a0, b0, a1, b1)
    f0 = _orthonormal_frame(a0, b0)
    f1 = _orthonormal_frame(a1, b1)
    return f1 @ np.swapaxes(f0, -1, -2)


def _scaled_rotation(rot: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``rot ** s``: the rotation a fraction ``s`` of the way from identity (geodesic)."""
    rot = np.asarray(rot, dtype=np.float64)
    rv = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_rotvec().reshape(*rot.shape[:-2], 3)
    return axis_angle_matrix(rv + 1e-300, np.linalg.norm(rv, axis=-1) * s)


def _apply(rot: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors: ``(..., 3, 3) @ (..., 3) -> (..., 3)``."""
    return np.einsum("...ij,...j->...i", rot, v)


def _transpose(rot: np.ndarray) -> np.ndarray:
    return np.swapaxes(rot, -1, -2)


# --------------------------------------------------------------------------------------
# Body frame and smooth profiles
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BodyFrame:
    """The subject's axes, derived from a rest skeleton (unit vectors, right-handed).

    ``up`` runs pelvis -> neck, ``left`` runs hip_r -> hip_l (made orthogonal to ``up``)
    and ``forward = left x up`` (the facing direction in a right-handed world).
    """

    left: np.ndarray
    up: np.ndarray
    forward: np.ndarray

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) float: columns (left, up, forward)."""
        return np.stack([self.left, self.up, self.forward], axis=-1)


SNAP_UP_DEGREES = 5.0
"""A body's up within this angle of a coordinate axis is taken as that axis."""


def _frame_from_points(
    pelvis: np.ndarray,
    neck: np.ndarray,
    hip_l: np.ndarray,
    hip_r: np.ndarray,
    snap_degrees: float = SNAP_UP_DEGREES,
) -> BodyFrame:
    up = _unit(np.asarray(neck, float) - pelvis)
    # A standing rest pose leans a little (MakeHuman's pelvis -> neck is about 1 degree
    # off vertical); movement in the plane normal to a leaning "up" would climb or sink
    # by 1 cm per 0.6 m. Skeletons stand along a world axis, so that axis is the floor
    # normal; a skeleton far from every axis keeps its own direction.
    axis = int(np.argmax(np.abs(up)))
    if abs(up[axis]) >= math.cos(math.radians(snap_degrees)):
        up = np.sign(up[axis]) * np.eye(3)[axis]
    side = np.asarray(hip_l, float) - hip_r
    left = _unit(side - np.dot(side, up) * up)
    return BodyFrame(left=left, up=up, forward=np.cross(left, up))


def body_frame(rest_joints: np.ndarray, snap_degrees: float = SNAP_UP_DEGREES) -> BodyFrame:
    """The body frame of a rest skeleton.

    Parameters
    ----------
    rest_joints : (15, 3) float, metres
        Rest joints in canonical order.
    snap_degrees : float
        If the pelvis -> neck direction is within this angle of a coordinate axis, up is
        that axis (so that the floor is level); 0 disables snapping.

    Returns
    -------
    BodyFrame
    """
    r = np.asarray(rest_joints, dtype=np.float64)
    pts = (r[_J[k]] for k in ("pelvis", "neck", "hip_l", "hip_r"))
    return _frame_from_points(*pts, snap_degrees=snap_degrees)


def _smootherstep(x: np.ndarray) -> np.ndarray:
    """0 -> 1 with zero first and second derivatives at both ends (C2)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def _bump(x: np.ndarray) -> np.ndarray:
    """sin^2(pi x) on [0, 1], zero outside: a C1 bump peaking at 1 in the middle."""
    x = np.asarray(x, dtype=np.float64)
    return np.where((x > 0) & (x < 1), np.sin(np.pi * x) ** 2, 0.0)


def _keyframes(knots: Sequence[float], values: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Periodic shape-preserving (PCHIP, C1) interpolation of keyframes over a cycle.

    PCHIP does not overshoot, so a held value (a planted foot, a zero angle) stays held.

    Parameters
    ----------
    knots : (K,) float
        Strictly increasing key phases in [0, 1).
    values : (K, ...) float
        Value at each key; the cycle wraps from the last key to the first.
    phase : (F,) float, cycles
        Where to evaluate (any real; only the fractional part matters).

    Returns
    -------
    (F, ...) float
    """
    # Imported here: scipy.interpolate costs every track job 0.17 s (the tracker reaches
    # this module through the registration's pose tools, which never interpolate).
    from scipy.interpolate import PchipInterpolator

    k = np.asarray(knots, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    # One copy of the cycle on each side is enough because PCHIP is local.
    x = np.concatenate([k - 1.0, k, k + 1.0, [k[0] + 2.0]])
    y = np.concatenate([v, v, v, v[:1]], axis=0)
    return PchipInterpolator(x, y, axis=0)(np.mod(phase, 1.0))


# --------------------------------------------------------------------------------------
# Limb kinematics on a rest skeleton
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Body:
    """A rest skeleton with its body frame; the context of the clip builders."""

    rest: np.ndarray
    frame: BodyFrame

    @property
    def L(self) -> np.ndarray:  # axis names as in the maths: L, U, Fw
        return self.frame.left

    @property
    def U(self) -> np.ndarray:
        return self.frame.up

    @property
    def Fw(self) -> np.ndarray:
        return self.frame.forward

    def leg(self, side: str) -> tuple[int, int, int]:
        return _J[f"hip_{side}"], _J[f"knee_{side}"], _J[f"ankle_{side}"]

    def arm(self, side: str) -> tuple[int, int, int]:
        return _J[f"shoulder_{side}"], _J[f"elbow_{side}"], _J[f"wrist_{side}"]

    def vec(self, a: int, b: int) -> np.ndarray:
        return self.rest[b] - self.rest[a]

    def knee_hinge(self, side: str) -> np.ndarray:
        """Rest knee axis: flexing by +angle about it swings the shin backwards."""
        hip, knee, _ = self.leg(side)
        return _unit(np.cross(self.Fw, self.vec(hip, knee)))

    def elbow_hinge(self, side: str) -> np.ndarray:
        """Rest elbow axis: flexing by +angle about it swings the forearm forwards."""
        sh, el, _ = self.arm(side)
        return _unit(np.cross(self.vec(sh, el), self.Fw))

    def elbow_rest_angle(self, side: str) -> float:
        """Rest elbow flexion (radians), measured about :meth:`elbow_hinge`."""
        sh, el, wr = self.arm(side)
        u, f, n = self.vec(sh, el), self.vec(el, wr), self.elbow_hinge(side)
        return float(np.arctan2(np.dot(np.cross(u, f), n), np.dot(u, f)))

    def arm_rest_abduction(self, side: str) -> float:
        """Angle (radians) of the rest upper arm from straight down, in the frontal plane."""
        sh, el, _ = self.arm(side)
        u = self.vec(sh, el)
        return float(np.arctan2(_SIDES[side] * np.dot(u, self.L), -np.dot(u, self.U)))

    def leg_reach(self, side: str) -> float:
        hip, knee, ankle = self.leg(side)
        return float(np.linalg.norm(self.vec(hip, knee)) + np.linalg.norm(self.vec(knee, ankle)))

    @property
    def size(self) -> float:
        """Leg length relative to an 0.8 m adult leg: scales the clips' step lengths."""
        return 0.5 * (self.leg_reach("l") + self.leg_reach("r")) / 0.8


def _joint_position(body: _Body, joint: int, pelvis_rot: np.ndarray, root: np.ndarray):
    """World position of a joint rigidly attached to the pelvis: (F, 3) metres."""
    p = body.rest[_J["pelvis"]]
    return p + root + _apply(pelvis_rot, body.rest[joint] - p)


def _leg_ik(
    body: _Body,
    side: str,
    pelvis_rot: np.ndarray,
    root: np.ndarray,
    target: np.ndarray,
    hinge: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Two-bone IK: hip and knee local rotations putting the ankle on ``target``.

    The knee is a hinge about its rest axis (:meth:`_Body.knee_hinge`), flexing only
    forwards from its straightest configuration; the knee axis is turned to ``hinge``
    (default: the rest axis carried by the pelvis), which fixes the leg's swivel. A target
    out of reach leaves the leg at its straightest, pointing at the target. The rest
    ankle as target with the pelvis at rest gives identity rotations.

    Parameters
    ----------
    pelvis_rot : (F, 3, 3) float
        Global pelvis rotation.
    root : (F, 3) float, metres
        Root translation.
    target : (F, 3) float, metres
        Wanted ankle positions.
    hinge : (F, 3) float, optional
        Wanted world direction of the knee axis.

    Returns
    -------
    hip_local, knee_local : (F, 3, 3) float
    """
    hip, knee, ankle = body.leg(side)
    u0, s0 = body.vec(hip, knee), body.vec(knee, ankle)
    h0 = body.knee_hinge(side)
    w = target - _joint_position(body, hip, pelvis_rot, root)
    d2 = np.sum(w * w, axis=-1)
    l1s, l2s = np.dot(u0, u0), np.dot(s0, s0)
    # |u0 + R(h0, k) s0|^2 = l1^2 + l2^2 + 2 (a cos k + b sin k), since u0 is normal to h0.
    a, b = np.dot(u0, s0 - np.dot(s0, h0) * h0), np.dot(u0, np.cross(h0, s0))
    m, phi = math.hypot(a, b), math.atan2(b, a)
    kappa = phi + np.arccos(np.clip((d2 - l1s - l2s) / (2.0 * m), -1.0, 1.0))
    knee_local = axis_angle_matrix(h0, kappa)
    v = u0 + _apply(knee_local, s0)
    if hinge is None:
        hinge = _apply(pelvis_rot, h0)
    hip_global = frame_alignment(v, h0, w, hinge)
    return _transpose(pelvis_rot) @ hip_global, knee_local


def _virtual_ankle(
    body: _Body, side: str, hip_flex: np.ndarray, knee_flex: np.ndarray
) -> np.ndarray:
    """Ankle position of a leg swung about the *rest* hip: (F, 3) metres.

    ``hip_flex`` (radians, + = thigh forwards) about the left axis and ``knee_flex``
    (radians, + = shin backwards) about the knee hinge; zero angles give the rest ankle.
    Used as an IK target so that the leg follows these angles while the pelvis moves.
    """
    hip, knee, ankle = body.leg(side)
    knee_rot = axis_angle_matrix(body.knee_hinge(side), knee_flex)
    leg = body.vec(hip, knee) + _apply(knee_rot, body.vec(knee, ankle))
    return body.rest[hip] + _apply(axis_angle_matrix(body.L, -hip_flex), leg)


def _pelvis_drop(
    body: _Body,
    pelvis_rot: np.ndarray,
    root: np.ndarray,
    targets: Mapping[str, np.ndarray],
    profile: np.ndarray | None = None,
    reach: float = 0.985,
) -> np.ndarray:
    """How far to lower the root (along up) so that no knee locks straight.

    Returns ``k * profile`` with the smallest ``k >= 0`` that keeps every leg's
    hip-ankle distance within ``reach`` x its length in every frame; a smooth
    ``profile`` keeps the motion smooth. With a profile, frames where it is 0 are the
    rest pose, so a leg may also be as straight as at rest; without one (a constant
    drop, for clips that never stand at rest) the knees stay soft throughout.

    Returns
    -------
    (F,) float, metres
    """
    soft = profile is None
    profile = np.ones(len(root)) if soft else np.asarray(profile, dtype=np.float64)
    k = 0.0
    for side, target in targets.items():
        w = _joint_position(body, body.leg(side)[0], pelvis_rot, root) - target
        vert = w @ body.U
        horiz2 = np.sum(w * w, axis=-1) - vert**2
        hip, _, ankle = body.leg(side)
        limit = reach * body.leg_reach(side)
        if not soft:
            limit = max(limit, float(np.linalg.norm(body.vec(hip, ankle))))
        need = vert - np.sqrt(np.maximum(limit**2 - horiz2, 0.0))
        ok = profile > 1e-6
        if np.any(ok):
            k = max(k, float(np.max(need[ok] / profile[ok])))
    return max(k, 0.0) * profile


def _arm_aim(
    body: _Body, side: str, upper_dir: np.ndarray, fore_dir: np.ndarray
) -> tuple[np.ndarray, float]:
    """Shoulder local rotation and elbow flexion change pointing the arm along the given
    body-relative directions.

    Parameters
    ----------
    upper_dir, fore_dir : (3,) float
        Wanted directions of the upper arm and forearm in the rest frame (not parallel).

    Returns
    -------
    shoulder : (3, 3) float
        Local shoulder rotation (the neck at rest).
    elbow_delta : float, radians
        Flexion about the elbow hinge to add to the rest flexion.
    """
    sh, el, _ = body.arm(side)
    n0 = body.elbow_hinge(side)
    n1 = _unit(np.cross(upper_dir, fore_dir))
    shoulder = frame_alignment(body.vec(sh, el), n0, upper_dir, n1)
    flex = math.acos(float(np.clip(np.dot(_unit(upper_dir), _unit(fore_dir)), -1, 1)))
    return shoulder, flex - body.elbow_rest_angle(side)


def _identity(n_frames: int) -> np.ndarray:
    return np.tile(np.eye(3), (n_frames, N_JOINTS, 1, 1))


def _set_leg(local, body, side, pelvis_rot, root, target, hinge=None) -> None:
    hip, knee, _ = body.leg(side)
    local[:, hip], local[:, knee] = _leg_ik(body, side, pelvis_rot, root, target, hinge)


def _rest_ankle_targets(body: _Body, n_frames: int) -> dict[str, np.ndarray]:
    return {s: np.tile(body.rest[body.leg(s)[2]], (n_frames, 1)) for s in _SIDES}


# --------------------------------------------------------------------------------------
# Procedural clips
# --------------------------------------------------------------------------------------

_Builder = Callable[[_Body, np.ndarray, "float | None"], tuple[np.ndarray, np.ndarray]]


def _clip_rest(body: _Body, phase: np.ndarray, cycles: float | None):
    """Standing still in the rest pose."""
    return _identity(len(phase)), np.zeros((len(phase), 3))


def _clip_walk(body: _Body, phase: np.ndarray, cycles: float | None):
    """Walking a circle about the rest position (turning left), arms swinging.

    Feet are planted during stance (ankle fixed on its footprint), lift with a heel rise
    and swing to the next footprint; the pelvis bobs, sways and rotates with the gait and
    the thorax counter-rotates. In a looping clip the circle closes after whole laps.
    """
    n = len(phase)
    stride = 0.72 * body.size  # per gait cycle (two steps), a slow walk
    if cycles is None:
        radius = 0.5 * body.size
    else:
        laps = max(1, round(cycles * stride / (2 * math.pi * 0.5 * body.size)))
        radius = cycles * stride / (2 * math.pi * laps)  # whole laps so the loop closes

    def heading(ph):
        return ph * stride / radius

    def left_dir(ph):
        return _apply(axis_angle_matrix(body.U, heading(ph)), body.L)

    pelvis0 = body.rest[_J["pelvis"]]
    # Circle centred on the rest pelvis; the subject walks along it facing its tangent.
    # Footprints sit between the rest hip and ankle widths (people walk narrower than
    # they stand in an A-pose).
    width = 0.5 * sum(abs(np.dot(body.vec(_J["pelvis"], j), body.L)) for j in body.leg("l")[::2])
    mid_stance, toe_off, lift_start, lift = 0.27, 0.55, 0.40, 0.11 * body.size
    targets = {}
    for side, offset in (("l", 0.0), ("r", 0.5)):
        x = phase - offset
        k = np.floor(x)
        frac = x - k
        ankle = body.rest[body.leg(side)[2]]
        ankle_h = np.dot(ankle - pelvis0, body.U)

        def footprint(kk, side=side, offset=offset, ankle_h=ankle_h):
            ph = kk + offset + mid_stance
            return (
                pelvis0
                - radius * left_dir(ph)
                + _SIDES[side] * width * left_dir(ph)
                + ankle_h * body.U
            )

        swing = _smootherstep((frac - toe_off) / (1.0 - toe_off))[:, None]
        horiz = (1 - swing) * footprint(k) + swing * footprint(k + 1)
        up = lift * _bump((frac - lift_start) / (1.0 - lift_start))
        targets[side] = horiz + up[:, None] * body.U
    two_pi = 2 * math.pi
    yaw = np.radians(-4.0) * np.cos(two_pi * phase)  # the swing-side hip leads
    pelvis_rot = axis_angle_matrix(body.U, heading(phase) + yaw)
    sway = 0.02 * body.size * np.sin(two_pi * phase)  # over the stance foot
    bob = 0.012 * body.size * np.cos(2 * two_pi * (phase - mid_stance))  # highest at mid-stance
    root = (sway[:, None] - radius) * left_dir(phase) + bob[:, None] * body.U
    root = root - _pelvis_drop(body, pelvis_rot, root, targets)[:, None] * body.U
    local = _identity(n)
    local[:, _J["pelvis"]] = pelvis_rot
    local[:, _J["neck"]] = axis_angle_matrix(body.U, -0.7 * yaw)
    for side in _SIDES:
        _set_leg(local, body, side, pelvis_rot, root, targets[side])
    for side, offset in (("l", 0.5), ("r", 0.0)):
        # Each arm swings forwards with the opposite leg.
        c = np.cos(two_pi * (phase - offset))
        sh, el, _ = body.arm(side)
        local[:, sh] = axis_angle_matrix(body.L, np.radians(-16.0) * c)
        local[:, el] = axis_angle_matrix(body.elbow_hinge(side), np.radians(10.0 + 8.0 * c))
    return local, root


def _clip_jumping_jacks(body: _Body, phase: np.ndarray, cycles: float | None):
    """Jumping jacks: hop the feet apart while the arms sweep overhead, hop back.

    Both feet leave the floor (about 7 cm) during the two hops of a cycle; the knees
    dip at each landing.
    """
    n = len(phase)
    spread = _keyframes([0.0, 0.1, 0.4, 0.6, 0.9], [0.0, 0.0, 1.0, 1.0, 0.0], phase)
    hop = 0.07 * body.size * (_bump((phase % 1 - 0.1) / 0.3) + _bump((phase % 1 - 0.6) / 0.3))
    dip = _bump((phase % 1 - 0.38) / 0.24) + _bump(((phase + 0.12) % 1) / 0.24)
    targets, vert = {}, 0.0
    for side in _SIDES:
        hip, _, ankle = body.leg(side)
        out = 0.17 * body.size * spread * _SIDES[side]
        targets[side] = body.rest[ankle] + out[:, None] * body.L + hop[:, None] * body.U
        # The hip height that keeps the rest hip-ankle distance with the feet apart.
        w = body.rest[hip] - body.rest[ankle]
        d2 = np.dot(w, w)
        h = w - np.dot(w, body.U) * body.U - out[:, None] * body.L
        vert = vert + 0.5 * (np.sqrt(d2 - np.sum(h * h, axis=-1)) - np.dot(w, body.U))
    root = (hop + vert - 0.05 * body.size * dip)[:, None] * body.U
    pelvis_rot = np.tile(np.eye(3), (n, 1, 1))
    local = _identity(n)
    for side in _SIDES:
        _set_leg(local, body, side, pelvis_rot, root, targets[side])
        sh, el, _ = body.arm(side)
        raise_ = (np.radians(165.0) - body.arm_rest_abduction(side)) * spread
        local[:, sh] = axis_angle_matrix(_SIDES[side] * body.Fw, raise_)
        local[:, el] = axis_angle_matrix(
            body.elbow_hinge(side), -0.7 * body.elbow_rest_angle(side) * spread
        )
    return local, root


def _clip_squat(body: _Body, phase: np.ndarray, cycles: float | None):
    """Squat down (knees about 105 degrees) with the arms raised forwards, and up."""
    n = len(phase)
    s = _keyframes([0.0, 0.1, 0.45, 0.55, 0.9], [0.0, 0.0, 1.0, 1.0, 0.0], phase)
    leg = np.mean([np.linalg.norm(body.vec(body.leg(x)[0], body.leg(x)[2])) for x in _SIDES])
    pitch = np.radians(30.0) * s
    pelvis_rot = axis_angle_matrix(body.L, pitch)
    root = (-0.42 * leg * s)[:, None] * body.U - (0.16 * leg * s)[:, None] * body.Fw
    targets = _rest_ankle_targets(body, n)
    root = root - _pelvis_drop(body, pelvis_rot, root, targets, s)[:, None] * body.U
    local = _identity(n)
    local[:, _J["pelvis"]] = pelvis_rot
    local[:, _J["neck"]] = axis_angle_matrix(body.L, -0.6 * pitch)
    for side in _SIDES:
        # Knees track slightly outwards over the toes.
        splay = axis_angle_matrix(body.U, _SIDES[side] * np.radians(8.0) * s)
        hinge = _apply(pelvis_rot @ splay, body.knee_hinge(side))
        _set_leg(local, body, side, pelvis_rot, root, targets[side], hinge)
        sh, el, _ = body.arm(side)
        local[:, sh] = axis_angle_matrix(body.elbow_hinge(side), np.radians(80.0) * s)
        local[:, el] = axis_angle_matrix(
            body.elbow_hinge(side), -0.7 * body.elbow_rest_angle(side) * s
        )
    return local, root


def _clip_kick(body: _Body, phase: np.ndarray, cycles: float | None):
    """A front kick with the right leg, then one with the left.

    The weight shifts over the standing foot first; the kicking leg winds up (hip back,
    knee bent), snaps forwards to about 70 degrees of hip flexion, recoils and returns.
    The arms open for balance.
    """
    n = len(phase)
    # Keyframes of one kick over half a cycle (x in [0, 0.5)).
    knots = [0.0, 0.07, 0.15, 0.255, 0.32, 0.40, 0.46]
    hip_k = np.radians([0.0, 0.0, -12.0, 70.0, 25.0, 0.0, 0.0])
    knee_k = np.radians([0.0, 0.0, 75.0, 12.0, 55.0, 0.0, 0.0])
    shift_k = [0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0]
    lean_k = np.radians([0.0, 0.0, 0.0, -10.0, -4.0, 0.0, 0.0])
    full = [*knots, *(0.5 + np.asarray(knots))]

    def both(values, sign=1.0):
        return np.concatenate([values, sign * np.asarray(values)])

    def kicking(values, first):  # the curve for one leg: kicks in one half only
        zeros = np.zeros(len(values))
        return np.concatenate([values, zeros] if first else [zeros, values])

    shift = _keyframes(full, both(shift_k, -1.0), phase)  # + = over the left foot
    lean = _keyframes(full, both(lean_k), phase)
    pelvis_rot = axis_angle_matrix(body.L, lean)
    leg_len = np.mean([body.leg_reach(x) for x in _SIDES])
    root = (0.045 * body.size * shift)[:, None] * body.L - (0.02 * leg_len * np.abs(shift))[
        :, None
    ] * body.U
    local = _identity(n)
    local[:, _J["pelvis"]] = pelvis_rot
    local[:, _J["neck"]] = axis_angle_matrix(body.L, -0.5 * lean)
    for side, first in (("r", True), ("l", False)):
        target = _virtual_ankle(
            body,
            side,
            _keyframes(full, kicking(hip_k, first), phase),
            _keyframes(full, kicking(knee_k, first), phase),
        )
        _set_leg(local, body, side, pelvis_rot, root, target)
        sh, el, _ = body.arm(side)
        local[:, sh] = axis_angle_matrix(_SIDES[side] * body.Fw, np.radians(35.0) * np.abs(shift))
        local[:, el] = axis_angle_matrix(body.elbow_hinge(side), np.radians(20.0) * np.abs(shift))
    return local, root


def _clip_spin(body: _Body, phase: np.ndarray, cycles: float | None):
    """A full turn about the vertical per cycle, stepping round on the spot.

    Each foot takes four steps per turn (alternating), lifted about 5 cm; the arms are
    held out and wave up and down twice per turn.
    """
    n = len(phase)
    psi = 2 * math.pi * phase
    pelvis_rot = axis_angle_matrix(body.U, psi)
    pivot = body.rest[_J["pelvis"]]
    steps, stance = 4, 0.5
    targets = {}
    for side, offset in (("l", 0.0), ("r", 0.5)):
        x = steps * phase + 0.25 + offset
        k = np.floor(x)
        move = (x - k - stance) / (1.0 - stance)
        foot_psi = 2 * math.pi / steps * (k + _smootherstep(move) - 0.25 - offset)
        ankle = body.rest[body.leg(side)[2]]
        rot = axis_angle_matrix(body.U, foot_psi)
        lift = 0.05 * body.size * _bump(move)
        targets[side] = pivot + _apply(rot, ankle - pivot) + lift[:, None] * body.U
    root = np.zeros((n, 3))
    root = root - _pelvis_drop(body, pelvis_rot, root, targets)[:, None] * body.U
    local = _identity(n)
    local[:, _J["pelvis"]] = pelvis_rot
    wave = np.sin(2 * math.pi * 2 * phase)
    for side in _SIDES:
        _set_leg(local, body, side, pelvis_rot, root, targets[side])
        sh, el, _ = body.arm(side)
        angle = np.radians(70.0 + 20.0 * wave) - body.arm_rest_abduction(side)
        local[:, sh] = axis_angle_matrix(_SIDES[side] * body.Fw, angle)
        local[:, el] = axis_angle_matrix(
            body.elbow_hinge(side), np.full(n, -0.5 * body.elbow_rest_angle(side))
        )
    return local, root


def _clip_arms_cross(body: _Body, phase: np.ndarray, cycles: float | None):
    """Forearms cross in front of the chest (left over right) and return to the sides.

    At the crossing each wrist is about 11 cm past the body midline and the forearms,
    some 18 cm in front of the shoulder line, pass 9 cm apart (the left one higher and
    further forwards) so that they touch rather than intersect.
    """
    n = len(phase)
    s = _keyframes([0.0, 0.1, 0.42, 0.58, 0.9], [0.0, 0.0, 1.0, 1.0, 0.0], phase)
    local = _identity(n)
    # (forward, up) of the upper arm and up of the forearm, per side: left over right.
    aims = {"l": (1.0, -0.35, 0.05), "r": (0.8, -0.75, -0.05)}
    for side, (fwd, down, rise) in aims.items():
        inward = -_SIDES[side] * body.L
        upper = fwd * body.Fw + down * body.U + 0.2 * inward
        fore = inward + 0.1 * body.Fw + rise * body.U
        shoulder, elbow = _arm_aim(body, side, upper, fore)
        sh, el, _ = body.arm(side)
        local[:, sh] = _scaled_rotation(np.broadcast_to(shoulder, (n, 3, 3)), s)
        local[:, el] = axis_angle_matrix(body.elbow_hinge(side), elbow * s)
    return local, np.zeros((n, 3))


def _clip_bend(body: _Body, phase: np.ndarray, cycles: float | None):
    """Bend forwards at the hips (about 75 degrees) with straight legs, arms hanging.

    The rigid torso pitches about the left axis, the hips shift back over the heels and
    the legs counter-rotate so that the feet stay planted.
    """
    n = len(phase)
    s = _keyframes([0.0, 0.1, 0.45, 0.55, 0.9], [0.0, 0.0, 1.0, 1.0, 0.0], phase)
    pitch = np.radians(75.0) * s
    pelvis_rot = axis_angle_matrix(body.L, pitch)
    back = 0.10 * body.size * np.sin(pitch)
    root = -back[:, None] * body.Fw
    targets = _rest_ankle_targets(body, n)
    # Soften the knees as far as the hips' shift back needs (about 1-2 cm).
    root = root - _pelvis_drop(body, pelvis_rot, root, targets, s)[:, None] * body.U
    local = _identity(n)
    local[:, _J["pelvis"]] = pelvis_rot
    local[:, _J["neck"]] = axis_angle_matrix(body.L, -0.3 * pitch)
    for side in _SIDES:
        _set_leg(local, body, side, pelvis_rot, root, targets[side])
        sh, _, _ = body.arm(side)
        # Arms hang almost plumb: undo most of the torso pitch (the neck adds -0.3).
        local[:, sh] = axis_angle_matrix(body.L, -0.55 * pitch)
    return local, root


#: Boxing: the arms' poses at the keyframes of one cycle (G guard, J straight punch,
#: H hook) and the knots. Each punch goes out in 0.05 of a cycle (0.15 s), holds 0.02
#: and comes back in 0.06: the fist moves 8-14 cm per frame at 30 frames per second.
_BOXING_KNOTS = [0.0, 0.08, 0.13, 0.15, 0.21, 0.36, 0.41, 0.43, 0.49, 0.64, 0.69, 0.71, 0.77]
_BOXING_POSES = {
    "l": "GGJJGGGGGGHHG",  # a jab, then a hook
    "r": "GGGGGGJJGGGGG",  # a cross between them
}
#: Hip turn about up (degrees, + turns the chest to the left) and lunge (fraction of the
#: forward shift) at the same knots: into the cross, back for the hook.
_BOXING_TURN = [0.0, 0.0, -8.0, -8.0, 0.0, 0.0, 25.0, 25.0, 0.0, 0.0, -20.0, -20.0, 0.0]
_BOXING_LUNGE = [0.0, 0.0, 0.3, 0.3, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.2, 0.2, 0.0]


def _boxing_aims(body: _Body, side: str, pose: str) -> tuple[np.ndarray, np.ndarray]:
    """Upper-arm and forearm directions of one boxing pose, in the rest frame."""
    out = _SIDES[side] * body.L
    if pose == "G":  # elbow down by the ribs, fist in front of the chin
        return -0.85 * body.U + 0.35 * body.Fw + 0.15 * out, (
            0.75 * body.U + 0.45 * body.Fw - 0.35 * out
        )
    if pose == "J":  # the arm straight out at shoulder height, toward the midline
        return body.Fw + 0.05 * body.U - 0.12 * out, body.Fw + 0.12 * body.U - 0.12 * out
    # H: the elbow raised to the side, the forearm swung across in front
    return 0.35 * body.Fw + 0.9 * out + 0.1 * body.U, 0.9 * body.Fw - 0.5 * out + 0.05 * body.U


def _clip_boxing(body: _Body, phase: np.ndarray, cycles: float | None):
    """Boxing: a left jab, a right cross and a left hook from a guard, fists at the chin.

    Each punch unfolds the forearm from the guard in 0.15 s (fists at 8-14 cm per frame
    at 30 fps); the hips turn into the cross with a short lunge forwards and back for the
    hook, the feet stay planted and the knees stay soft.
    """
    n = len(phase)
    local = _identity(n)
    turn = np.radians(_keyframes(_BOXING_KNOTS, np.asarray(_BOXING_TURN), phase))
    lunge = _keyframes(_BOXING_KNOTS, np.asarray(_BOXING_LUNGE), phase)
    pelvis_rot = axis_angle_matrix(body.U, turn)
    root = (0.10 * body.size * lunge)[:, None] * body.Fw
    targets = _rest_ankle_targets(body, n)
    # A fighter's stance: knees soft throughout (no profile: a constant drop).
    root = root - _pelvis_drop(body, pelvis_rot, root, targets)[:, None] * body.U
    local[:, _J["pelvis"]] = pelvis_rot
    local[:, _J["neck"]] = axis_angle_matrix(body.U, -0.4 * turn)
    for side in _SIDES:
        _set_leg(local, body, side, pelvis_rot, root, targets[side])
        aims = [_boxing_aims(body, side, pose) for pose in _BOXING_POSES[side]]
        upper = _keyframes(_BOXING_KNOTS, np.array([a[0] for a in aims]), phase)
        fore = _keyframes(_BOXING_KNOTS, np.array([a[1] for a in aims]), phase)
        sh, el, _ = body.arm(side)
        # The aims are in the chest's frame (the punches turn with it); a clip holds a
        # few hundred frames, each arm's aim is solved frame by frame.
        solved = [_arm_aim(body, side, u, f) for u, f in zip(upper, fore, strict=True)]
        local[:, sh] = np.array([shoulder for shoulder, _ in solved])
        flex = np.array([elbow for _, elbow in solved])
        local[:, el] = axis_angle_matrix(body.elbow_hinge(side), flex)
    return local, root


@dataclass(frozen=True)
class _ClipSpec:
    builder: _Builder
    period: float  # seconds per cycle at speed 1


_CLIPS: dict[str, _ClipSpec] = {
    "rest": _ClipSpec(_clip_rest, 1.0),
    "walk": _ClipSpec(_clip_walk, 1.1),
    "jumping_jacks": _ClipSpec(_clip_jumping_jacks, 1.3),
    "squat": _ClipSpec(_clip_squat, 3.0),
    "kick": _ClipSpec(_clip_kick, 3.6),
    "spin": _ClipSpec(_clip_spin, 4.0),
    "arms_cross": _ClipSpec(_clip_arms_cross, 3.0),
    "bend": _ClipSpec(_clip_bend, 4.0),
    "boxing": _ClipSpec(_clip_boxing, 3.0),
}
_ALIASES = {"static": "rest"}


def list_motions() -> tuple[str, ...]:
    """Names accepted by :func:`make_motion` (``"static"`` is an alias of ``"rest"``)."""
    return tuple(_CLIPS)


def clip_cycles(name: str, n_frames: int, fps: float = 30.0, speed: float = 1.0) -> float:
    """Number of cycles a procedural clip holds.

    A clip at least half a cycle long is a seamless loop holding a whole number of
    cycles: ``max(1, round(speed * c1))`` with ``c1 = max(1, round(duration / period))``
    the count at speed 1 (so speed 2 is exactly twice as many). A shorter clip is a plain
    stretch of the motion at its natural rate from phase 0 and does not loop.

    Returns
    -------
    float
        Cycles covered by the clip (``speed * duration / period`` for a short clip).
    """
    spec = _CLIPS[_ALIASES.get(name, name)]
    duration = n_frames / fps
    if duration < 0.5 * spec.period:
        return speed * duration / spec.period
    return float(max(1, round(speed * max(1, round(duration / spec.period)))))


def make_motion(
    name: str,
    rest_joints: np.ndarray,
    n_frames: int,
    fps: float = 30.0,
    speed: float = 1.0,
) -> Motion:
    """A procedural motion clip for a rest skeleton.

    Parameters
    ----------
    name : str
        One of :func:`list_motions` (or ``"static"``).
    rest_joints : (15, 3) float, metres
        Rest skeleton in canonical order; axes and proportions are read from it.
    n_frames : int
        Number of frames F (>= 1).
    fps : float
        Frames per second.
    speed : float
        Multiplies the cycle rate (see :func:`clip_cycles` for the rounding that keeps
        a clip a seamless loop).

    Returns
    -------
    Motion
        ``local_rotations`` (F, 15, 3, 3), ``root_translation`` (F, 3) in metres.

    Raises
    ------
    InputError
        Unknown name or non-positive ``n_frames``, ``fps`` or ``speed``.
    """
    key = _ALIASES.get(name, name)
    if key not in _CLIPS:
        raise InputError(f"unknown motion {name!r}; known: {', '.join(list_motions())}")
    if int(n_frames) < 1 or not fps > 0 or not speed > 0:
        raise InputError(
            f"motion {name!r}: n_frames, fps and speed must be positive "
            f"(got {n_frames}, {fps}, {speed})"
        )
    rest = np.asarray(rest_joints, dtype=np.float64)
    if rest.shape != (N_JOINTS, 3) or not np.all(np.isfinite(rest)):
        raise InputError(f"motion {name!r}: rest joints must be finite ({N_JOINTS}, 3)")
    spec = _CLIPS[key]
    n = int(n_frames)
    cycles = clip_cycles(key, n, fps, speed)
    looping = n / fps >= 0.5 * spec.period
    phase = cycles * np.arange(n) / n if looping else speed * np.arange(n) / fps / spec.period
    local, root = spec.builder(_Body(rest, body_frame(rest)), phase, cycles if looping else None)
    for leaf in LEAVES:  # a leaf's rotation moves nothing; keep it exactly identity
        local[:, leaf] = np.eye(3)
    return Motion(name=key, fps=fps, local_rotations=local, root_translation=root)


# --------------------------------------------------------------------------------------
# BVH
# --------------------------------------------------------------------------------------

_CHANNEL_NAMES = {
    f"{axis}{kind}": (kind, axis) for axis in "XYZ" for kind in ("position", "rotation")
}


@dataclass(frozen=True)
class BvhClip:
    """A parsed BVH file. End sites are nodes without channels.

    Attributes
    ----------
    path : str
        File the clip was read from (for messages).
    names : tuple of str, (J,)
        Node names; an end site is named ``<parent>_End``.
    parents : (J,) int
        Parent node index, -1 for a root; parents come before children.
    offsets : (J, 3) float, file units
        Rest offset of each node from its parent.
    channels : tuple of tuple of str, (J,)
        Channel names of each node in file order (e.g. ``("Zrotation", "Yrotation",
        "Xrotation")``); empty for end sites.
    end_site : (J,) bool
        Whether a node is an end site.
    frame_time : float, seconds
    motion : (F, C) float
        Channel values per frame; angles in degrees.
    """

    path: str
    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_site: np.ndarray
    frame_time: float
    motion: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def fps(self) -> float:
        """Frames per second; within 1e-3 of an integer it is that integer (files store
        e.g. ``.0083333`` for 120 Hz)."""
        fps = 1.0 / self.frame_time
        return float(round(fps)) if abs(fps - round(fps)) < 1e-3 else fps

    @property
    def channel_start(self) -> np.ndarray:
        """(J,) int: column of each node's first channel in :attr:`motion`."""
        counts = np.array([len(c) for c in self.channels], dtype=np.int64)
        return np.concatenate([[0], np.cumsum(counts)[:-1]])

    def index(self, name: str) -> int:
        """Node index of a name; ``KeyError`` if absent."""
        return self.names.index(name)


class _Tokens:
    """Whitespace tokens of the hierarchy with their line numbers, for messages."""

    def __init__(self, path: str, lines: list[str]) -> None:
        self.path = path
        self.items = [(tok, i + 1) for i, line in enumerate(lines) for tok in line.split()]
        self.pos = 0

    def error(self, message: str, line: int | None = None) -> InputError:
        if line is None:
            line = self.items[min(self.pos, len(self.items) - 1)][1] if self.items else 1
        return InputError(f"{self.path}: line {line}: {message}")

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            last = self.items[-1][1] if self.items else 1
            raise self.error(f"unexpected end of file, expected {what}", last)
        item = self.items[self.pos]
        self.pos += 1
        return item

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def expect(self, word: str) -> int:
        tok, line = self.next(repr(word))
        if tok.upper() != word.upper():
            raise self.error(f"expected {word!r}, got {tok!r}", line)
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            raise self.error(f"expected {what}, got {tok!r}", line) from None
        if not math.isfinite(value):
            raise self.error(f"{what} is not finite: {tok!r}", line)
        return value


def _parse_hierarchy(tokens: _Tokens):
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end: list[bool] = []

    def node(parent: int, is_end: bool) -> None:
        if is_end:
            tokens.expect("Site")
            name = f"{names[parent]}_End"
        else:
            name, _ = tokens.next("joint name")
        index = len(names)
        names.append(name)
        parents.append(parent)
        end.append(is_end)
        tokens.expect("{")
        tokens.expect("OFFSET")
        offsets.append([tokens.number("OFFSET value") for _ in range(3)])
        chans: tuple[str, ...] = ()
        if not is_end:
            tokens.expect("CHANNELS")
            count_tok, line = tokens.next("channel count")
            if not count_tok.isdigit():
                raise tokens.error(f"expected a channel count, got {count_tok!r}", line)
            chan_list = []
            for _ in range(int(count_tok)):
                tok, line = tokens.next("channel name")
                if tok not in _CHANNEL_NAMES:
                    raise tokens.error(
                        f"expected a channel name (Xposition .. Zrotation), got {tok!r}", line
                    )
                chan_list.append(tok)
            chans = tuple(chan_list)
        channels.append(chans)
        while True:
            tok, line = tokens.next("'JOINT', 'End Site' or '}'")
            if tok == "}":
                return
            if is_end:
                raise tokens.error(f"expected '}}' closing the end site, got {tok!r}", line)
            if tok.upper() == "JOINT":
                node(index, False)
            elif tok.upper() == "END":
                node(index, True)
            else:
                raise tokens.error(f"expected 'JOINT', 'End Site' or '}}', got {tok!r}", line)

    tokens.expect("HIERARCHY")
    while tokens.peek() is not None and tokens.peek().upper() == "ROOT":
        tokens.next("ROOT")
        node(-1, False)
    if not names:
        raise tokens.error("expected 'ROOT'")
    return names, parents, offsets, channels, end


def read_bvh(path: str | Path) -> BvhClip:
    """Read a BVH motion file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    BvhClip

    Raises
    ------
    InputError
        One line naming the file (and line) for a missing, unreadable, malformed or
        truncated file: e.g. ``"walk.bvh: line 12: expected 'OFFSET', got 'CHANNELS'"``.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise InputError(f"{path}: BVH file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read BVH file ({exc})") from None
    lines = text.splitlines()
    motion_at = next((i for i, ln in enumerate(lines) if ln.strip().upper() == "MOTION"), None)
    if motion_at is None:
        raise InputError(f"{path}: no MOTION section (not a BVH file, or truncated)")
    tokens = _Tokens(str(path), lines[:motion_at])
    names, parents, offsets, channels, end = _parse_hierarchy(tokens)
    if tokens.peek() is not None:
        raise tokens.error(f"unexpected {tokens.peek()!r} after the hierarchy")

    header = _Tokens(str(path), [""] * (motion_at + 1) + lines[motion_at + 1 : motion_at + 3])
    header.expect("Frames:")
    n_frames_f = header.number("frame count")
    header.expect("Frame")
    header.expect("Time:")
    frame_time = header.number("frame time")
    if n_frames_f < 0 or n_frames_f != int(n_frames_f):
        raise InputError(f"{path}: line {motion_at + 2}: bad frame count {n_frames_f:g}")
    if not frame_time > 0:
        raise InputError(f"{path}: line {motion_at + 3}: frame time must be positive")
    n_frames = int(n_frames_f)
    n_channels = sum(len(c) for c in channels)

    first = motion_at + 3
    data = [(i + 1, ln) for i, ln in enumerate(lines[first:], start=first) if ln.strip()]
    if len(data) < n_frames:
        last = data[-1][0] if data else first
        raise InputError(
            f"{path}: line {last}: truncated, {len(data)} of {n_frames} frames present"
        )
    if len(data) > n_frames:
        raise InputError(
            f"{path}: line {data[n_frames][0]}: {len(data)} frame lines, header says {n_frames}"
        )
    counts = np.array([len(ln.split()) for _, ln in data], dtype=np.int64)
    bad = np.flatnonzero(counts != n_channels)
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"{path}: line {data[i][0]}: expected {n_channels} channel values, got {counts[i]}"
        )
    try:
        values = np.array(" ".join(ln for _, ln in data).split(), dtype=np.float64)
    except ValueError:
        for lineno, ln in data:  # only on error: find the offending line
            for tok in ln.split():
                try:
                    float(tok)
                except ValueError:
                    raise InputError(
                        f"{path}: line {lineno}: non-numeric channel value {tok!r}"
                    ) from None
        raise
    motion = values.reshape(n_frames, n_channels)
    if not np.all(np.isfinite(motion)):
        row = int(np.flatnonzero(~np.all(np.isfinite(motion), axis=1))[0])
        raise InputError(f"{path}: line {data[row][0]}: non-finite channel value")
    return BvhClip(
        path=str(path),
        names=tuple(names),
        parents=np.asarray(parents, dtype=np.int64),
        offsets=np.asarray(offsets, dtype=np.float64),
        channels=tuple(channels),
        end_site=np.asarray(end, dtype=bool),
        frame_time=float(frame_time),
        motion=motion,
    )


def _frame_indices(n_frames: int, frames) -> np.ndarray:
    if frames is None:
        return np.arange(n_frames)
    if isinstance(frames, tuple) and len(frames) == 2:
        frames = slice(*frames)
    if isinstance(frames, slice):
        return np.arange(n_frames)[frames]
    idx = np.asarray(frames, dtype=np.int64)
    if idx.ndim != 1 or np.any((idx < -n_frames) | (idx >= n_frames)):
        raise IndexError(f"frame indices out of range for {n_frames} frames")
    return idx % n_frames


def bvh_local_transforms(clip: BvhClip, frames=None) -> tuple[np.ndarray, np.ndarray]:
    """Per-node local rotation and translation from the channels.

    Rotation channels compose in file order (``Zrotation Yrotation Xrotation`` means
    ``Rz @ Ry @ Rx``); a position channel replaces that component of the offset.

    Parameters
    ----------
    clip : BvhClip
    frames : None, slice, (start, stop) or (F,) int
        Frames to pose (default all).

    Returns
    -------
    rotations : (F, J, 3, 3) float
    translations : (F, J, 3) float, file units
    """
    idx = _frame_indices(clip.n_frames, frames)
    data = clip.motion[idx]
    n, n_nodes = len(idx), len(clip.names)
    rot = np.tile(np.eye(3), (n, n_nodes, 1, 1))
    trans = np.tile(clip.offsets, (n, 1, 1))
    for j, (chans, start) in enumerate(zip(clip.channels, clip.channel_start, strict=True)):
        axes, cols = "", []
        for c, name in enumerate(chans):
            kind, axis = _CHANNEL_NAMES[name]
            if kind == "position":
                trans[:, j, "XYZ".index(axis)] = data[:, start + c]
            else:
                axes += axis
                cols.append(start + c)
        # Intrinsic (upper-case) sequences in chunks of three: the same matrix product.
        for k in range(0, len(axes), 3):
            seq, ang = axes[k : k + 3], data[:, cols[k : k + 3]]
            rot[:, j] = rot[:, j] @ Rotation.from_euler(seq, ang, degrees=True).as_matrix()
    return rot, trans


def bvh_forward_kinematics(clip: BvhClip, frames=None) -> tuple[np.ndarray, np.ndarray]:
    """Global node positions and rotations of a BVH clip.

    Parameters
    ----------
    clip : BvhClip
    frames : None, slice, (start, stop) or (F,) int
        Frames to pose (default all).

    Returns
    -------
    positions : (F, J, 3) float, file units and axes
    rotations : (F, J, 3, 3) float
        Global rotation of each node (an end site has its parent's).
    """
    local_rot, local_t = bvh_local_transforms(clip, frames)
    pos = np.empty_like(local_t)
    rot = np.empty_like(local_rot)
    for j, p in enumerate(clip.parents):
        if p < 0:
            rot[:, j], pos[:, j] = local_rot[:, j], local_t[:, j]
        else:
            rot[:, j] = rot[:, p] @ local_rot[:, j]
            pos[:, j] = pos[:, p] + _apply(rot[:, p], local_t[:, j])
    return pos, rot


def bvh_rest_positions(clip: BvhClip) -> np.ndarray:
    """(J, 3) float: node positions with all channels zero except none (offsets only)."""
    pos = np.zeros((len(clip.names), 3))
    for j, p in enumerate(clip.parents):
        pos[j] = clip.offsets[j] + (pos[p] if p >= 0 else 0.0)
    return pos


CMU_JOINT_MAP: dict[str, tuple[str, ...]] = {
    "pelvis": ("Hips",),
    "neck": ("Neck1", "Neck"),
    # Our head joint is the crown: the end of CMU's head bone where there is one.
    "head": ("Head_End", "Head"),
    "shoulder_l": ("LeftArm",),
    "elbow_l": ("LeftForeArm",),
    "wrist_l": ("LeftHand",),
    "shoulder_r": ("RightArm",),
    "elbow_r": ("RightForeArm",),
    "wrist_r": ("RightHand",),
    "hip_l": ("LeftUpLeg",),
    "knee_l": ("LeftLeg",),
    "ankle_l": ("LeftFoot",),
    "hip_r": ("RightUpLeg",),
    "knee_r": ("RightLeg",),
    "ankle_r": ("RightFoot",),
}
"""Default BVH node for each canonical joint (CMU naming); the first name present wins."""


def _resolve_map(clip: BvhClip, joint_map) -> np.ndarray:
    merged = dict(CMU_JOINT_MAP)
    for key, value in (joint_map or {}).items():
        if key not in _J:
            raise InputError(f"{clip.path}: joint map names unknown joint {key!r}")
        merged[key] = (value,) if isinstance(value, str) else tuple(value)
    out = np.empty(N_JOINTS, dtype=np.int64)
    for name, j in _J.items():
        found = [c for c in merged[name] if c in clip.names]
        if not found:
            raise InputError(f"{clip.path}: no node {' or '.join(merged[name])} for joint {name!r}")
        out[j] = clip.index(found[0])
    return out


def _resample(local: np.ndarray, root: np.ndarray, src_fps: float, fps: float):
    """Resample a motion to ``fps``: slerp per joint, linear root (vectorised per joint)."""
    n = local.shape[0]
    t_src = np.arange(n) / src_fps
    n_out = max(1, int(math.floor(t_src[-1] * fps + 1e-9)) + 1)
    t_out = np.arange(n_out) / fps
    out = np.empty((n_out, N_JOINTS, 3, 3))
    for j in range(N_JOINTS):
        if n == 1:
            out[:, j] = local[0, j]
        else:
            out[:, j] = Slerp(t_src, Rotation.from_matrix(local[:, j]))(t_out).as_matrix()
    root_out = np.stack([np.interp(t_out, t_src, root[:, k]) for k in range(3)], axis=-1)
    return out, root_out


def retarget_bvh(
    clip: BvhClip,
    rest_joints: np.ndarray,
    joint_map: Mapping[str, str | Sequence[str]] | None = None,
    frames=None,
    fps: float | None = None,
    *,
    recentre: str = "mean",
    contact_speed: float = 0.15,
) -> Motion:
    """Retarget a BVH clip to the canonical skeleton with the given rest joints.

    Method. Both skeletons get a body frame (left, up, forward) from their rest poses
    (pelvis, neck and hips); the rotation ``A`` between the two frames converts BVH
    vectors to ours, whatever either file's axes. For a limb joint the BVH global
    rotation of its mapped node, in our axes, is followed by a constant correction
    taking our rest bone direction to the BVH rest bone direction (smallest rotation, so
    the twist of the BVH is kept; this is what turns an A-pose into a T-pose), then by a
    per-frame swing that makes the bone point exactly at the mapped child node. The
    pelvis and neck (several children) take the least-squares rotation (Kabsch) of their
    child directions from the BVH rest pose to each frame, times the same kind of rest
    correction; this folds the BVH spine's bending into our rigid torso. Then
    ``local = G_parent^T G``. The root follows the BVH hips scaled by the ratio of our
    leg length to the BVH's, re-centred horizontally, and lifted so that at foot
    contacts (frames where an ankle moves slower than ``contact_speed``) the ankles are
    at their rest height (the median over contacts); jumps keep their height.

    Parameters
    ----------
    clip : BvhClip
    rest_joints : (15, 3) float, metres
    joint_map : mapping, optional
        Canonical joint name -> BVH node name (or candidates, first present wins);
        overrides :data:`CMU_JOINT_MAP` entry by entry. End sites are ``<parent>_End``.
    frames : None, slice, (start, stop) or (F,) int
        BVH frames to use (default all).
    fps : float, optional
        Output rate; default the BVH's. Resampled by slerp (rotations) and linear
        interpolation (root).
    recentre : {"mean", "box", "none"}
        Horizontal re-centring of the root path: subtract its mean, the centre of its
        bounding box, or nothing (then the root follows the BVH hips' offset from the
        BVH rest position).
    contact_speed : float, m/s
        Ankle speed below which a foot counts as planted, for the floor height.

    Returns
    -------
    Motion
        Named after the file stem.

    Raises
    ------
    InputError
        A mapped node missing from the file, no frames selected, a bad ``recentre`` or
        ``fps``.
    """
    rest = np.asarray(rest_joints, dtype=np.float64)
    nodes = _resolve_map(clip, joint_map)
    idx = _frame_indices(clip.n_frames, frames)
    if idx.size == 0:
        raise InputError(f"{clip.path}: no frames selected")
    pos_b, rot_b = bvh_forward_kinematics(clip, idx)
    rest_b = bvh_rest_positions(clip)
    ours = body_frame(rest)
    theirs = _frame_from_points(
        *(rest_b[nodes[_J[k]]] for k in ("pelvis", "neck", "hip_l", "hip_r"))
    )
    a = ours.matrix @ theirs.matrix.T  # BVH vectors -> our axes (a proper rotation)
    pos = _apply(a, pos_b)  # (F, J, 3)
    rest_c = rest_b @ a.T
    rot = a @ rot_b[:, nodes] @ a.T  # (F, 15, 3, 3) mapped nodes' rotations, our axes

    def leg_length(points):
        return np.mean(
            [
                np.linalg.norm(points[k] - points[h]) + np.linalg.norm(points[a_] - points[k])
                for h, k, a_ in ((9, 10, 11), (12, 13, 14))
            ]
        )

    scale = leg_length(rest) / leg_length(rest_c[nodes])  # metres per BVH unit

    n = len(idx)
    glob = np.empty((n, N_JOINTS, 3, 3))
    local = np.empty((n, N_JOINTS, 3, 3))
    for j in range(N_JOINTS):
        p = PARENTS[j]
        kids = CHILDREN[j]
        if not kids:
            glob[:, j] = glob[:, p]
        else:
            ours_vec = np.stack([rest[c] - rest[j] for c in kids])
            rest_vec = np.stack([rest_c[nodes[c]] - rest_c[nodes[j]] for c in kids])
            now_vec = np.stack([pos[:, nodes[c]] - pos[:, nodes[j]] for c in kids], axis=1)
            if len(kids) == 1:
                correction = rotation_between(ours_vec[0], rest_vec[0])
                g = rot[:, j] @ correction
                glob[:, j] = rotation_between(_apply(g, ours_vec[0]), now_vec[:, 0]) @ g
            else:
                # Least squares over child positions (not directions), so that the long
                # pelvis -> neck vector dominates the short hip offsets.
                correction = kabsch(ours_vec, rest_vec)
                glob[:, j] = kabsch(rest_vec, now_vec) @ correction
        local[:, j] = glob[:, j] if p < 0 else _transpose(glob[:, p]) @ glob[:, j]
    for leaf in LEAVES:
        local[:, leaf] = np.eye(3)

    hips = pos[:, nodes[0]]
    root = scale * (hips - rest_c[nodes[0]])
    up = ours.up
    horiz = root - np.outer(root @ up, up)
    if recentre == "mean":
        root = root - horiz.mean(axis=0)
    elif recentre == "box":
        lo, hi = horiz.min(axis=0), horiz.max(axis=0)
        root = root - 0.5 * (lo + hi)
    elif recentre != "none":
        raise InputError(f"recentre must be 'mean', 'box' or 'none', got {recentre!r}")

    # Floor: our ankles at their rest height where a foot is planted.
    joints = forward_kinematics(rest, local, root)[0]
    src_fps = clip.fps
    heights, contact = [], []
    for ankle in (_J["ankle_l"], _J["ankle_r"]):
        traj = joints[:, ankle]
        speed = np.linalg.norm(np.gradient(traj, axis=0), axis=-1) * src_fps if n > 1 else [0.0]
        heights.append((traj - rest[ankle]) @ up)
        contact.append(np.asarray(speed) < contact_speed)
    heights, contact = np.stack(heights), np.stack(contact)
    # Never planted (a jump, a very short clip): the lowest ankle goes on the floor.
    lift = -float(np.median(heights[contact]) if contact.any() else np.min(heights))
    root = root + lift * up

    motion_fps = src_fps
    if fps is not None and not math.isclose(fps, src_fps):
        if not fps > 0:
            raise InputError(f"{clip.path}: target fps must be positive, got {fps}")
        local, root = _resample(local, root, src_fps, fps)
        motion_fps = fps
    return Motion(
        name=Path(clip.path).stem,
        fps=motion_fps,
        local_rotations=local,
        root_translation=root,
    )
