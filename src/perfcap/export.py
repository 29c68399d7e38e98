"""Exports of a tracked sequence: BVH skeleton, joints CSV and an animated glTF mesh.

``export_fits`` reads the fit files of a sequence and writes, into one folder:

``skeleton.bvh``
    The 15-joint motion as a BVH hierarchy (:func:`write_bvh`).
``joints.csv``
    Joint positions per frame, in the dataset's world frame (:func:`write_joints_csv`).
``mesh.glb``
    The fitted surfaces as one binary glTF 2.0 file (:func:`write_mesh_sequence`).

Axes
    BVH and glTF are +Y up (glTF mandates it; BVH tools such as Blender's importer and
    three.js' ``BVHLoader`` assume it), while the dataset declares its own ``up``. Both
    files therefore store ``C @ x`` for a world point ``x``, where ``C``
    (:func:`up_rotation`) is a proper rotation (never a mirror, so the subject's left stays
    left) taking the dataset's up axis to +Y: ``+z`` up maps ``(x, y, z) -> (x, z, -y)``
    (a -90 degree turn about X, so a subject facing -Y faces +Z), ``+y`` up is the
    identity; an up along X maps ``(x, y, z) -> (y, x, -z)`` for ``+x``. The CSV keeps the
    dataset's own axes so that it compares directly with the fits and the ground truth.

Units
    Metres everywhere by default: Blender imports BVH and glTF at one file unit per
    metre, and glTF is metres by specification. ``write_bvh(..., units="cm")`` writes
    centimetres for MotionBuilder/Maya, which assume BVH is in centimetres.

Why a glTF with morph targets rather than an OBJ sequence
    One ``.glb`` holds the first frame's mesh, one morph target per frame (float32
    displacement from the first frame) and an animation of the morph weights at the
    dataset's frame rate. Blender (shape keys with keyframes) and three.js (``GLTFLoader``)
    open it natively as one animated object (Maya through a glTF plug-in, or via
    Blender), whereas an OBJ sequence needs a sequence add-on or a script in each of them
    and has no timing. It is also about 5 times smaller: 100 frames of 5000 vertices take
    6.2 MB (12 bytes per vertex per frame, faces stored once) against 34 MB of ASCII OBJ
    that repeat the faces in every frame. Interpolation is ``LINEAR`` between one-hot
    weight keys, which is exact at every frame and blends neighbouring frames' vertices
    linearly in between. trimesh's glTF exporter has no morph targets, so the file is
    written here from the glTF 2.0 JSON and a binary buffer.

Skeleton solve (:func:`joint_rotations`)
    Rotations follow the pose convention of :mod:`perfcap.body`. A joint with one child
    turns its bone by the minimal rotation (swing, no twist) from the rest direction,
    carried by the parent's frame, to the tracked direction; pelvis and neck, which have
    three children, take the least-squares (Kabsch) rotation of their children's rest
    offsets onto the tracked ones. Leaves keep their parent's frame. ``export_fits`` gives
    the BVH bones the reference directions and the sequence's mean tracked lengths
    (:func:`sequence_skeleton`), so a re-imported skeleton matches the tracked joints
    exactly (to the file's 1e-6 precision) when their bone lengths are constant, and
    otherwise deviates by the accumulated length changes about those means;
    :func:`skeleton_error` measures it.
"""

from __future__ import annotations

import json
import os
import struct
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from perfcap.body import forward_kinematics
from perfcap.errors import InputError
from perfcap.fit import load_fit
from perfcap.io import atomic_output
from perfcap.rotations import kabsch
from perfcap.skeleton import CHILDREN, JOINT_NAMES, LEAVES, N_JOINTS, PARENTS, PART_JOINTS

UP_AXES: tuple[str, ...] = ("+x", "-x", "+y", "-y", "+z", "-z")
"""Accepted values of a dataset's ``up`` (the same as :mod:`perfcap.dataset`)."""

EULER_ORDER = "ZXY"
"""BVH rotation channel order: ``R = Rz(a) @ Rx(b) @ Ry(c)`` (intrinsic, as BVH readers
compose channels in file order). With +Y up the yaw comes last, so a subject turning about
the vertical never reaches the Euler singularity (which is at 90 degrees about the
lateral X axis); this is also the original Biovision order."""

UNITS: dict[str, float] = {"m": 1.0, "cm": 100.0}
"""BVH length units and their scale from metres."""

BVH_DECIMALS = 6
"""Decimals of BVH numbers: 1e-6 m (or cm) and 1e-6 degree, far below the 1 mm budget."""

# End Site offsets of the leaves, as a fraction of a rest bone's length (the skeleton
# has no head top, hands or feet, so these stand in for them): the head top continues
# neck -> head, a hand continues its forearm, a toe points forward from its ankle.
_HEAD_TOP = 0.5
_HAND = 0.35
_FOOT = 0.5

_J = {name: i for i, name in enumerate(JOINT_NAMES)}

# glTF 2.0 constants.
_GLB_MAGIC = 0x46546C67  # "glTF"
_CHUNK_JSON = 0x4E4F534A  # "JSON"
_CHUNK_BIN = 0x004E4942  # "BIN\0"
_FLOAT = 5126
_UNSIGNED_INT = 5125
_ARRAY_BUFFER = 34962
_ELEMENT_ARRAY_BUFFER = 34963
_TRIANGLES = 4


# --------------------------------------------------------------------------------------
# Input checks and axes
# --------------------------------------------------------------------------------------


def _joints_array(joints: np.ndarray, name: str = "joints") -> np.ndarray:
    """``joints`` as finite float64 (F, 15, 3), or a one-line ValueError."""
    arr = np.asarray(joints, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (N_JOINTS, 3):
        raise ValueError(f"{name} must have shape (F, {N_JOINTS}, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite values")
    return arr


def _rest_array(rest_joints: np.ndarray) -> np.ndarray:
    """``rest_joints`` as finite float64 (15, 3), or a one-line ValueError."""
    rest = np.asarray(rest_joints, dtype=np.float64)
    if rest.shape != (N_JOINTS, 3):
        raise ValueError(f"rest_joints must have shape ({N_JOINTS}, 3), got {rest.shape}")
    if not np.all(np.isfinite(rest)):
        raise ValueError("rest_joints has non-finite values")
    return rest


def _check_fps(fps: float) -> float:
    fps = float(fps)
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps}")
    return fps


def up_rotation(up: str) -> np.ndarray:
    """The proper rotation taking a dataset's up axis to +Y (BVH and glTF axes).

    Parameters
    ----------
    up : str
        One of :data:`UP_AXES`, e.g. ``"+z"``.

    Returns
    -------
    C : (3, 3) float64
        Rows are the world directions that become BVH/glTF X, Y and Z; ``C @ x`` maps a
        world point to the file's axes. ``det(C) = +1`` (handedness, hence left and right,
        are kept).
    """
    if up not in UP_AXES:
        raise ValueError(f"up must be one of {', '.join(UP_AXES)}, got {up!r}")
    axis = "xyz".index(up[1])
    row_y = np.eye(3)[axis] * (1.0 if up[0] == "+" else -1.0)
    # Keep world X as file X unless X is the up axis; then world Y takes its place.
    row_x = np.eye(3)[1 if axis == 0 else 0]
    return np.stack([row_x, row_y, np.cross(row_x, row_y)])


# --------------------------------------------------------------------------------------
# Skeleton: rotations from tracked joints
# --------------------------------------------------------------------------------------


def _swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Minimal rotations taking directions ``a`` to ``b``, shape (..., 3) -> (..., 3, 3).

    A zero-length direction (collapsed bone) gives the identity instead of NaN, and
    opposite directions turn by 180 degrees about an axis perpendicular to ``a``.
    """
    a, b = np.broadcast_arrays(np.asarray(a, np.float64), np.asarray(b, np.float64))
    na = np.linalg.norm(a, axis=-1)
    nb = np.linalg.norm(b, axis=-1)
    ok = (na > 1e-12) & (nb > 1e-12)
    ua = a / np.where(ok, na, 1.0)[..., None]
    ub = b / np.where(ok, nb, 1.0)[..., None]
    axis = np.cross(ua, ub)
    sin = np.linalg.norm(axis, axis=-1)
    cos = np.sum(ua * ub, axis=-1)
    angle = np.where(ok, np.arctan2(sin, cos), 0.0)
    # Parallel or antiparallel: the cross product vanishes; any perpendicular axis works
    # for the 180-degree case (and the angle is 0 in the parallel case).
    other = np.where(np.abs(ua[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    perp = np.cross(ua, other)
    axis = np.where((sin < 1e-12)[..., None], perp, axis)
    axis /= np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-300)
    rotvec = (axis * angle[..., None]).reshape(-1, 3)
    return Rotation.from_rotvec(rotvec).as_matrix().reshape(*a.shape[:-1], 3, 3)


def joint_rotations(joints: np.ndarray, rest_joints: np.ndarray) -> np.ndarray:
    """Local joint rotations that point each rest bone along the tracked bone.

    Parameters
    ----------
    joints : (F, 15, 3) float, metres
        Tracked joints per frame, canonical order.
    rest_joints : (15, 3) float, metres
        Reference skeleton (the model's joints at the first frame).

    Returns
    -------
    local : (F, 15, 3, 3) float64
        Local rotations in the pose convention of :mod:`perfcap.body` (relative to the
        parent, in world-aligned rest axes); with ``root_translation = joints[:, 0] -
        rest_joints[0]``, :func:`perfcap.body.forward_kinematics` reproduces ``joints``
        wherever their bone lengths equal the rest ones. Single-child joints get the swing
        from the parent-carried rest bone to the tracked bone; pelvis and neck the Kabsch
        fit of their children's offsets; leaves (no bone) the identity.
    """
    x = _joints_array(joints)
    rest = _rest_array(rest_joints)
    n_frames = len(x)
    eye = np.broadcast_to(np.eye(3), (n_frames, 3, 3))
    glob = np.empty((n_frames, N_JOINTS, 3, 3))
    local = np.empty((n_frames, N_JOINTS, 3, 3))
    # PARENTS lists every parent before its children, so one pass in index order works.
    for j in range(N_JOINTS):
        parent = PARENTS[j]
        g_parent = eye if parent < 0 else glob[:, parent]
        children = CHILDREN[j]
        if not children:
            g = g_parent
        elif len(children) == 1:
            c = children[0]
            carried = np.einsum("fab,b->fa", g_parent, rest[c] - rest[j])
            g = _swing(carried, x[:, c] - x[:, j]) @ g_parent
        else:
            idx = list(children)
            g = kabsch(rest[idx] - rest[j], x[:, idx] - x[:, j, None, :])
        glob[:, j] = g
        local[:, j] = np.swapaxes(g_parent, -1, -2) @ g
    return local


def sequence_skeleton(joints: np.ndarray, rest_joints: np.ndarray) -> np.ndarray:
    """The rest skeleton with the sequence's mean bone lengths and mean joint groups.

    A BVH has one offset per bone. Tracked bones keep their lengths only up to the
    tracker's tolerance and may differ from the reference by a constant (the fit places
    joints slightly differently from the model's rig): using the sequence's mean lengths
    removes that constant from every re-imported position, leaving only the variation.
    Likewise the children of pelvis and neck take their mean tracked offsets in their
    parent's (Kabsch) frame, so that a group whose shape differs from the reference by
    a constant (say, a pelvis joint a millimetre forward) is reproduced exactly.

    Parameters
    ----------
    joints : (F, 15, 3) float, metres
        Tracked joints (F >= 1).
    rest_joints : (15, 3) float, metres
        Reference skeleton: the bone directions.

    Returns
    -------
    (15, 3) float64, metres
        Same root, same bone directions, mean tracked lengths.
    """
    x = _joints_array(joints)
    rest = _rest_array(rest_joints)
    if len(x) == 0:
        return rest.copy()
    offsets = rest - rest[PARENTS]
    offsets[0] = 0.0
    for j in range(1, N_JOINTS):
        length = np.linalg.norm(offsets[j])
        tracked = np.linalg.norm(x[:, j] - x[:, PARENTS[j]], axis=-1).mean()
        if length > 0:
            offsets[j] *= tracked / length
    for part in PART_JOINTS:
        kids = np.asarray(CHILDREN[part])
        if len(kids) < 2:
            continue
        seen = x[:, kids] - x[:, part, None, :]  # (F, k, 3)
        for _ in range(3):  # alternate: frames given the offsets, offsets given the frames
            frames = kabsch(offsets[kids], seen)  # (F, 3, 3)
            offsets[kids] = np.einsum("fba,fkb->ka", frames, seen) / len(x)
    out = rest.copy()
    for j in range(1, N_JOINTS):  # parents come before children
        out[j] = out[PARENTS[j]] + offsets[j]
    return out


def skeleton_error(joints: np.ndarray, rest_joints: np.ndarray) -> np.ndarray:
    """Distance from each tracked joint to the rest-length skeleton posed to follow it.

    This is the position error of a re-imported :func:`write_bvh` file (before its
    1e-6 rounding): zero when the tracked bone lengths are the rest ones, otherwise the
    bone-length changes accumulated along each chain (and the Kabsch residual at pelvis
    and neck).

    Parameters
    ----------
    joints : (F, 15, 3) float, metres
    rest_joints : (15, 3) float, metres

    Returns
    -------
    (F, 15) float64, metres
    """
    x = _joints_array(joints)
    rest = _rest_array(rest_joints)
    posed, _ = forward_kinematics(rest, joint_rotations(x, rest), x[:, 0] - rest[0])
    return np.linalg.norm(posed - x, axis=-1)


# --------------------------------------------------------------------------------------
# BVH
# --------------------------------------------------------------------------------------


def _end_sites(rest_bvh: np.ndarray) -> dict[int, np.ndarray]:
    """End Site offset of each leaf joint in BVH axes (+Y up), same units as ``rest_bvh``."""
    up = np.array([0.0, 1.0, 0.0])
    side = rest_bvh[_J["hip_l"]] - rest_bvh[_J["hip_r"]]
    left = side - side @ up * up
    left /= max(np.linalg.norm(left), 1e-12)
    forward = np.cross(left, up)  # right-handed: left x up is where the subject faces
    sites = {}
    for leaf in LEAVES:
        parent = PARENTS[leaf]
        bone = rest_bvh[leaf] - rest_bvh[parent]
        if JOINT_NAMES[leaf].startswith("ankle"):
            sites[leaf] = forward * _FOOT * np.linalg.norm(bone)
        else:
            sites[leaf] = bone * (_HEAD_TOP if leaf == _J["head"] else _HAND)
    return sites


def _rounded(values: np.ndarray) -> np.ndarray:
    """Values rounded to the file's decimals, without negative zeros ("-0.000000")."""
    return np.round(np.asarray(values, np.float64), BVH_DECIMALS) + 0.0


def _fmt(values: np.ndarray) -> str:
    return " ".join(f"{v:.{BVH_DECIMALS}f}" for v in _rounded(values))


def _hierarchy(rest_bvh: np.ndarray) -> list[str]:
    """HIERARCHY lines; the root's OFFSET is zero and its position channels absolute."""
    sites = _end_sites(rest_bvh)
    rot = " ".join(f"{axis}rotation" for axis in EULER_ORDER)
    lines = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        pad = "  " * depth
        if PARENTS[j] < 0:
            # Readers disagree on whether the root OFFSET adds to its position channels;
            # a zero OFFSET with absolute positions reads the same in all of them.
            lines.append(f"{pad}ROOT {JOINT_NAMES[j]}")
            lines.append(f"{pad}{{")
            lines.append(f"{pad}  OFFSET {_fmt(np.zeros(3))}")
            lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition {rot}")
        else:
            lines.append(f"{pad}JOINT {JOINT_NAMES[j]}")
            lines.append(f"{pad}{{")
            lines.append(f"{pad}  OFFSET {_fmt(rest_bvh[j] - rest_bvh[PARENTS[j]])}")
            lines.append(f"{pad}  CHANNELS 3 {rot}")
        if j in sites:
            lines.append(f"{pad}  End Site")
            lines.append(f"{pad}  {{")
            lines.append(f"{pad}    OFFSET {_fmt(sites[j])}")
            lines.append(f"{pad}  }}")
        for c in CHILDREN[j]:
            emit(c, depth + 1)
        lines.append(f"{pad}}}")

    emit(0, 0)
    return lines


def _preorder() -> list[int]:
    """Joints in the depth-first order of the BVH hierarchy (the MOTION column order)."""
    order: list[int] = []

    def visit(j: int) -> None:
        order.append(j)
        for c in CHILDREN[j]:
            visit(c)

    visit(0)
    return order


def write_bvh(
    path: str | os.PathLike,
    joints: np.ndarray,
    rest_joints: np.ndarray,
    fps: float,
    up: str = "+z",
    units: str = "m",
) -> None:
    """Write the tracked skeleton motion as a BVH file (+Y up, ZXY Euler angles in degrees).

    Parameters
    ----------
    path : path-like
        Destination ``.bvh``; written atomically.
    joints : (F, 15, 3) float, metres
        Tracked joints per frame in the dataset's world frame, canonical order. F may be
        0 (a hierarchy with an empty motion).
    rest_joints : (15, 3) float, metres
        Reference skeleton, giving the bone OFFSETs (rest lengths and directions).
    fps : float
        Frames per second; ``Frame Time`` is ``1 / fps``.
    up : str
        The dataset's up axis (:data:`UP_AXES`); see the module docstring for the mapping
        to BVH's +Y up.
    units : str
        ``"m"`` (default; Blender, three.js) or ``"cm"`` (MotionBuilder, Maya).

    Notes
    -----
    The root ``pelvis`` has channels ``Xposition Yposition Zposition Zrotation Xrotation
    Yrotation`` (absolute position, zero OFFSET), every other joint ``Zrotation Xrotation
    Yrotation``; head, wrists and ankles end in End Sites. Angles come from
    :func:`joint_rotations` through scipy's Euler decomposition, which stays exact at the
    singularity (90 degrees about X), and are unwrapped over frames so that tools
    interpolating between frames do not spin through 360 degrees.
    """
    x = _joints_array(joints)
    rest = _rest_array(rest_joints)
    fps = _check_fps(fps)
    if units not in UNITS:
        raise ValueError(f"units must be one of {', '.join(UNITS)}, got {units!r}")
    scale = UNITS[units]
    c = up_rotation(up)
    rest_bvh = scale * rest @ c.T

    order = _preorder()
    n_frames = len(x)
    local = joint_rotations(x, rest)
    # The same rotation expressed in file axes: L' = C L C^T.
    local_bvh = c @ local[:, order] @ c.T
    with warnings.catch_warnings():
        # At the singularity scipy warns and sets the last angle to zero; the angles
        # still compose to the exact rotation, which is all a BVH reader needs.
        warnings.simplefilter("ignore", UserWarning)
        euler = Rotation.from_matrix(local_bvh.reshape(-1, 3, 3)).as_euler(
            EULER_ORDER, degrees=True
        )
    euler = euler.reshape(n_frames, len(order) * 3)
    if n_frames > 1:
        euler = np.unwrap(euler, period=360.0, axis=0)
    root = scale * x[:, 0] @ c.T
    motion = np.concatenate([root, euler], axis=1)

    lines = _hierarchy(rest_bvh)
    lines += ["MOTION", f"Frames: {n_frames}", f"Frame Time: {1.0 / fps:.8f}"]
    with atomic_output(path) as tmp, open(tmp, "w", encoding="ascii", newline="\n") as fh:
        fh.write("\n".join(lines) + "\n")
        if n_frames:
            # Every line, the last included, ends with a newline: some readers drop an
            # unterminated last frame.
            np.savetxt(fh, _rounded(motion), fmt=f"%.{BVH_DECIMALS}f", delimiter=" ", newline="\n")


# --------------------------------------------------------------------------------------
# Joints CSV
# --------------------------------------------------------------------------------------


def joints_csv_columns() -> list[str]:
    """Column names of :func:`write_joints_csv`, in order."""
    cols = ["frame", "time"]
    cols += [f"{name}_{axis}" for name in JOINT_NAMES for axis in "xyz"]
    return [*cols, "status"]


def write_joints_csv(
    path: str | os.PathLike,
    frames: Sequence[int] | np.ndarray,
    joints: np.ndarray,
    fps: float,
    statuses: Sequence[str] | None = None,
) -> None:
    """Write joint positions per frame as CSV (one row per frame).

    Parameters
    ----------
    path : path-like
        Destination ``.csv``; written atomically.
    frames : (F,) int
        Frame numbers.
    joints : (F, 15, 3) float, metres
        Joints in the dataset's world frame (not converted to +Y up), canonical order.
    fps : float
        Frames per second.
    statuses : sequence of F str, optional
        Fit status per frame (``reference``, ``ok``, ...); empty strings when omitted.

    Notes
    -----
    Columns: ``frame``, ``time`` (seconds since the first frame, ``(frame - frames[0]) /
    fps``, as in the BVH and glTF animations), ``<joint>_x``, ``<joint>_y``,
    ``<joint>_z`` for the 15 joints in canonical order (metres, 6 decimals = 1 um), and
    ``status``.
    """
    import pandas as pd

    x = _joints_array(joints)
    fps = _check_fps(fps)
    frames = np.asarray(frames)
    if frames.shape != (len(x),) or (len(x) and not np.issubdtype(frames.dtype, np.integer)):
        raise ValueError(
            f"frames must be {len(x)} integers (one per frame), got shape {frames.shape} "
            f"of {frames.dtype}"
        )
    statuses = [""] * len(x) if statuses is None else [str(s) for s in statuses]
    if len(statuses) != len(x):
        raise ValueError(f"statuses must have one entry per frame ({len(x)}), got {len(statuses)}")
    frames = frames.astype(np.int64)
    time = (frames - frames[0]) / fps if len(frames) else np.zeros(0)
    cols = joints_csv_columns()
    table = pd.DataFrame(x.reshape(len(x), 3 * N_JOINTS), columns=cols[2:-1])
    table.insert(0, "time", time)
    table.insert(0, "frame", frames)
    table["status"] = statuses
    with atomic_output(path) as tmp:
        table.to_csv(tmp, index=False, float_format="%.6f", lineterminator="\n")


# --------------------------------------------------------------------------------------
# Mesh sequence: binary glTF with one morph target per frame
# --------------------------------------------------------------------------------------


def _pad4(data: bytes, fill: bytes) -> bytes:
    return data + fill * (-len(data) % 4)


def _glb(document: dict, binary: bytes) -> bytes:
    """A GLB container: 12-byte header, JSON chunk (space-padded), BIN chunk (zero-padded)."""
    json_chunk = _pad4(json.dumps(document, separators=(",", ":")).encode("utf-8"), b" ")
    bin_chunk = _pad4(binary, b"\x00")
    total = 12 + 8 + len(json_chunk) + 8 + len(bin_chunk)
    return b"".join(
        [
            struct.pack("<III", _GLB_MAGIC, 2, total),
            struct.pack("<II", len(json_chunk), _CHUNK_JSON),
            json_chunk,
            struct.pack("<II", len(bin_chunk), _CHUNK_BIN),
            bin_chunk,
        ]
    )


def write_mesh_sequence(
    path: str | os.PathLike,
    vertices: np.ndarray,
    faces: np.ndarray,
    fps: float,
    frames: Sequence[int] | np.ndarray | None = None,
    up: str = "+z",
) -> None:
    """Write a mesh sequence as one animated binary glTF (``.glb``) with morph targets.

    Parameters
    ----------
    path : path-like
        Destination ``.glb``; written atomically.
    vertices : (F, V, 3) float, metres
        Vertices per frame in the dataset's world frame, one topology (F >= 1).
    faces : (T, 3) int
        Triangles indexing ``vertices`` (T >= 1).
    fps : float
        Frames per second of the animation.
    frames : (F,) int, optional
        Frame numbers, for the morph target names (``frame_000042``) and key times
        ``(frame - frames[0]) / fps``; default ``0 .. F-1``.
    up : str
        The dataset's up axis; vertices are stored as ``C @ v`` (:func:`up_rotation`),
        glTF being +Y up.

    Notes
    -----
    Layout: the base mesh (POSITION float32, uint32 indices) is frame 0; morph target
    ``k`` holds ``float32(C v_k) - float32(C v_0)`` for every frame ``k`` (target 0 is
    zero, so target index = frame index); their accessors share one buffer view with a
    12-byte stride. Mesh ``extras.targetNames`` names the targets (read by Blender and
    three.js). One animation drives the node's morph weights with ``LINEAR``
    interpolation between one-hot keys at the frame times. Normals are not stored; the
    viewers compute them. The dense weight keys take ``4 F^2`` bytes (4 MB at 1000
    frames, beside 60 MB of targets for 5000 vertices); viewers keep one uniform per
    target, so sequences of more than about 1000 frames are best split into several files.
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 3 or v.shape[-1] != 3:
        raise ValueError(f"vertices must have shape (F, V, 3), got {v.shape}")
    n_frames, n_vertices = v.shape[:2]
    if n_frames == 0 or n_vertices == 0:
        raise ValueError(f"a mesh sequence needs at least one frame and vertex, got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError("vertices have non-finite values")
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be a non-empty (T, 3) integer array, got {f.shape}")
    if f.min() < 0 or f.max() >= n_vertices:
        raise ValueError(f"faces index vertices outside 0..{n_vertices - 1}")
    fps = _check_fps(fps)
    frame_ids = np.arange(n_frames) if frames is None else np.asarray(frames)
    if frame_ids.shape != (n_frames,) or not np.issubdtype(frame_ids.dtype, np.integer):
        raise ValueError(f"frames must be {n_frames} integers (one per frame)")

    c = up_rotation(up)
    pos = (v @ c.T).astype(np.float32)  # (F, V, 3), glTF axes
    base = pos[0]
    disp = pos - base  # float32 on both sides: base + disp[k] is pos[k] to one rounding
    indices = f.astype(np.uint32).reshape(-1)
    times = ((frame_ids - frame_ids[0]) / fps).astype(np.float32)
    weights = np.eye(n_frames, dtype=np.float32)  # key k: target k at weight 1

    blobs = [base.tobytes(), indices.tobytes(), disp.tobytes(), times.tobytes()]
    blobs.append(weights.tobytes())
    offsets = np.concatenate([[0], np.cumsum([len(b) for b in blobs])]).astype(int)
    views = [
        {"buffer": 0, "byteOffset": int(offsets[0]), "byteLength": len(blobs[0])},
        {"buffer": 0, "byteOffset": int(offsets[1]), "byteLength": len(blobs[1])},
        {"buffer": 0, "byteOffset": int(offsets[2]), "byteLength": len(blobs[2])},
        {"buffer": 0, "byteOffset": int(offsets[3]), "byteLength": len(blobs[3])},
        {"buffer": 0, "byteOffset": int(offsets[4]), "byteLength": len(blobs[4])},
    ]
    views[0]["target"] = _ARRAY_BUFFER
    views[1]["target"] = _ELEMENT_ARRAY_BUFFER
    # Several accessors read the targets' view, which the spec allows only with a stride.
    views[2].update(target=_ARRAY_BUFFER, byteStride=12)

    def vec3(view: int, offset: int, data: np.ndarray) -> dict:
        # POSITION accessors (base and targets) must carry exact float32 bounds.
        return {
            "bufferView": view,
            "byteOffset": offset,
            "componentType": _FLOAT,
            "count": n_vertices,
            "type": "VEC3",
            "min": [float(m) for m in data.min(axis=0)],
            "max": [float(m) for m in data.max(axis=0)],
        }

    accessors = [
        vec3(0, 0, base),
        {
            "bufferView": 1,
            "componentType": _UNSIGNED_INT,
            "count": len(indices),
            "type": "SCALAR",
        },
    ]
    accessors += [vec3(2, k * n_vertices * 12, disp[k]) for k in range(n_frames)]
    time_acc, weight_acc = len(accessors), len(accessors) + 1
    accessors.append(
        {
            "bufferView": 3,
            "componentType": _FLOAT,
            "count": n_frames,
            "type": "SCALAR",
            "min": [float(times.min())],
            "max": [float(times.max())],
        }
    )
    accessors.append(
        {"bufferView": 4, "componentType": _FLOAT, "count": n_frames**2, "type": "SCALAR"}
    )
    names = [f"frame_{int(k):06d}" for k in frame_ids]
    document = {
        "asset": {"version": "2.0", "generator": "perfcap.export"},
        "extras": {"source_up": up, "units": "m", "fps": fps},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "surface", "mesh": 0}],
        "meshes": [
            {
                "name": "surface",
                "primitives": [
                    {
                        "attributes": {"POSITION": 0},
                        "indices": 1,
                        "mode": _TRIANGLES,
                        "targets": [{"POSITION": 2 + k} for k in range(n_frames)],
                    }
                ],
                "weights": [0.0] * n_frames,
                "extras": {"targetNames": names},
            }
        ],
        "animations": [
            {
                "name": "sequence",
                "samplers": [{"input": time_acc, "output": weight_acc, "interpolation": "LINEAR"}],
                "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
            }
        ],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": int(offsets[-1])}],
    }
    with atomic_output(path) as tmp:
        tmp.write_bytes(_glb(document, b"".join(blobs)))


# --------------------------------------------------------------------------------------
# Whole sequence
# --------------------------------------------------------------------------------------


def export_fits(
    fit_paths: Sequence[str | os.PathLike],
    faces: np.ndarray,
    rest_joints: np.ndarray,
    fps: float,
    up: str,
    out_dir: str | os.PathLike,
) -> dict:
    """Read a sequence's fit files and write ``skeleton.bvh``, ``joints.csv``, ``mesh.glb``.

    Parameters
    ----------
    fit_paths : sequence of path-like
        Fit NPZ files (:mod:`perfcap.fit`) in frame order, consecutive or evenly spaced.
    faces : (T, 3) int
        The model's triangles (the fits share its topology).
    rest_joints : (15, 3) float, metres
        Reference skeleton (the model's joints at the first frame): the BVH's bone
        directions; its bone lengths are the sequence's means (:func:`sequence_skeleton`).
    fps : float
        The dataset's frames per second.
    up : str
        The dataset's up axis (:data:`UP_AXES`).
    out_dir : path-like
        Output folder (created); each file is written atomically.

    Returns
    -------
    dict
        ``bvh``, ``csv``, ``mesh``: the paths written; ``frames``: the frame count;
        ``bvh_error_mm``: mean and max over frames and joints of the BVH's position error
        against the tracked joints (bone-length changes, :func:`skeleton_error`).

    Raises
    ------
    InputError
        No fit files, unreadable or inconsistent fits, frames out of order or unevenly
        spaced.
    """
    if not fit_paths:
        raise InputError("export: no fit files given")
    if up not in UP_AXES:
        raise InputError(f"export: up must be one of {', '.join(UP_AXES)}, got {up!r}")
    try:
        rest = _rest_array(rest_joints)
    except ValueError as exc:
        raise InputError(f"export: {exc}") from None
    fits = [load_fit(fit_paths[0])]
    n_vertices = len(fits[0]["vertices"])
    fits += [load_fit(p, n_vertices=n_vertices) for p in fit_paths[1:]]
    frames = np.array([fit["frame"] for fit in fits], dtype=np.int64)
    steps = np.diff(frames)
    uneven = np.flatnonzero((steps <= 0) | (steps != steps[:1]))
    if len(uneven):
        bad = int(uneven[0])
        raise InputError(
            f"{fit_paths[bad + 1]}: frame {frames[bad + 1]} after frame {frames[bad]}; "
            "fits must be in increasing, evenly spaced frame order"
        )
    step = int(steps[0]) if len(steps) else 1
    joints = np.stack([fit["joints"] for fit in fits])
    rest = sequence_skeleton(joints, rest)
    vertices = np.stack([fit["vertices"] for fit in fits])
    statuses = [fit["status"] for fit in fits]

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"bvh": out / "skeleton.bvh", "csv": out / "joints.csv", "mesh": out / "mesh.glb"}
    try:
        # Every `step`-th frame was exported: the BVH's frame time stretches accordingly.
        write_bvh(paths["bvh"], joints, rest, fps / step, up=up)
        write_joints_csv(paths["csv"], frames, joints, fps, statuses)
        write_mesh_sequence(paths["mesh"], vertices, faces, fps, frames=frames, up=up)
    except ValueError as exc:
        raise InputError(f"export to {out}: {exc}") from None
    err = skeleton_error(joints, rest)
    return {
        **paths,
        "frames": len(frames),
        "bvh_error_mm": {"mean": float(err.mean() * 1e3), "max": float(err.max() * 1e3)},
    }
