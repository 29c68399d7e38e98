"""What a registration works on: the frame's observation (silhouettes, contours, hull)
and the subject (a rest-pose body to pose), with the pose edits every step uses."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from perfcap.articulated import (
    ArticulatedState,
    pose_articulated,
)
from perfcap.body import forward_kinematics
from perfcap.cameras import Camera
from perfcap.errors import InputError
from perfcap.motion import rotation_between
from perfcap.shape import Shape, shaped_body
from perfcap.silhouette import (
    consistent_fields,
    distance_field,
    outer_contour,
)
from perfcap.skeleton import CHILDREN, JOINT_NAMES, N_JOINTS, PARENTS

#: Body-frame axes of the rest pose: the subject's left, forward and up.
LEFT, FORWARD, UP = np.array([1.0, 0, 0]), np.array([0, -1.0, 0]), np.array([0, 0, 1.0])


logger = logging.getLogger("perfcap")


UP_VECTORS: dict[str, np.ndarray] = {
    "+x": np.array([1.0, 0.0, 0.0]),
    "-x": np.array([-1.0, 0.0, 0.0]),
    "+y": np.array([0.0, 1.0, 0.0]),
    "-y": np.array([0.0, -1.0, 0.0]),
    "+z": np.array([0.0, 0.0, 1.0]),
    "-z": np.array([0.0, 0.0, -1.0]),
}
"""World direction of each up-axis name of ``dataset.json``."""


STATURE_GUESS = (1.5, 2.0)
"""Range of the first stature guess (the hull's height is clipped to it), metres."""


STATURE_RANGE = (1.45, 2.05)
"""Statures the pose search tries (the fit may leave it), metres."""


PERSON_HEIGHT = (0.8, 2.6)
"""A hull whose extent along the up axis falls outside this (metres) is not one person."""


PERSON_WIDTH = 2.6
"""Largest horizontal extent of one person's hull, metres."""


MIN_VIEWS = 3
"""Views that must see the subject (non-empty silhouettes) for a registration."""


J = {name: i for i, name in enumerate(JOINT_NAMES)}


LIMBS: tuple[tuple[str, str, str], ...] = (
    ("hip_l", "knee_l", "ankle_l"),
    ("hip_r", "knee_r", "ankle_r"),
    ("shoulder_l", "elbow_l", "wrist_l"),
    ("shoulder_r", "elbow_r", "wrist_r"),
)
"""The four two-bone chains of the pose search, legs first (they carry the body)."""


@dataclass(frozen=True)
class Observation:
    """What one frame shows, prepared for registration.

    Attributes
    ----------
    frame : int
    cameras : list of Camera
        Views with a non-empty silhouette.
    masks : list of (H, W) bool
    fields : list of DistanceField
        Outside distance fields of the silhouettes.
    refine_fields : list of DistanceField
        Those the free-form refinement moves the surface toward (see :func:`observe`'s
        ``consistent``).
    contours : list of (n, 2) float
        Outer contour pixels of the silhouettes.
    sizes : (n_views,) float, pixels
        Larger side of each silhouette's bounding box.
    hull_points, hull_normals : (n, 3) float
        A seeded subsample of the hull's vertices and their outward normals.
    hull_centroid : (3,) float, metres
        Area-weighted centroid of the hull's surface.
    up : (3,) float
        Unit up vector of the world.
    floor : float, metres
        Lowest hull point along ``up``.
    height : float, metres
        The hull's extent along ``up``.
    voxel_size : float, metres
    """

    frame: int
    cameras: list
    masks: list
    fields: list
    refine_fields: list
    contours: list
    sizes: np.ndarray
    hull_points: np.ndarray
    hull_normals: np.ndarray
    hull_centroid: np.ndarray
    up: np.ndarray
    floor: float
    height: float
    voxel_size: float


HULL_SAMPLE = 4000
"""Hull vertices used by the fit's hull term."""


def surface_centroid(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted centroid of a triangle mesh's surface, (3,) metres."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return (tri.mean(axis=1) * area[:, None]).sum(axis=0) / max(area.sum(), 1e-12)


def observe(
    cameras: list[Camera],
    masks: list[np.ndarray | None],
    hull_vertices: np.ndarray,
    hull_faces: np.ndarray,
    hull_normals: np.ndarray,
    up: str,
    voxel_size: float,
    frame: int,
    seed: int = 0,
    consistent: bool = False,
) -> Observation:
    """Check that a frame can be registered and prepare its silhouettes and hull.

    Parameters
    ----------
    cameras : list of Camera
    masks : list of (H, W) bool or None
        Silhouettes (None for a missing view).
    hull_vertices, hull_faces, hull_normals : arrays
        The frame's visual hull (:class:`perfcap.hull.HullResult`).
    up : str
        The dataset's up axis (``"+y"``, ``"+z"``, ...).
    voxel_size : float, metres
        The hull's voxel.
    frame : int
    seed : int
        Seed of the hull subsample.
    consistent : bool
        Make the refinement's fields of the silhouettes without the pixels the hull
        does not explain (:func:`perfcap.silhouette.hull_consistent`: blobs one camera
        alone sees; the hull drawn into every view); otherwise they are ``fields``.

    Returns
    -------
    Observation

    Raises
    ------
    InputError
        Fewer than :data:`MIN_VIEWS` views see the subject, an empty hull, or a hull
        too small or too large for one person; the message names the frame.
    """
    where = f"register: frame {frame}"
    if up not in UP_VECTORS:
        raise InputError(f"{where}: unknown up axis {up!r}; valid: {', '.join(UP_VECTORS)}")
    seen = [(c, np.asarray(m, bool)) for c, m in zip(cameras, masks, strict=True) if m is not None]
    seen = [(c, m) for c, m in seen if m.any()]
    if len(seen) < MIN_VIEWS:
        raise InputError(
            f"{where}: only {len(seen)} views see the subject (a registration needs {MIN_VIEWS})"
        )
    if len(hull_vertices) == 0:
        raise InputError(f"{where}: the visual hull is empty (the silhouettes do not intersect)")
    u = UP_VECTORS[up]
    heights = hull_vertices @ u
    floor, extent = float(heights.min()), float(np.ptp(heights))
    flat = hull_vertices - np.outer(heights, u)
    width = float(np.max(np.ptp(flat, axis=0)))
    if extent < PERSON_HEIGHT[0]:
        raise InputError(
            f"{where}: hull too small for a person ({extent:.2f} m high along {up}, "
            f"at least {PERSON_HEIGHT[0]} m expected)"
        )
    if extent > PERSON_HEIGHT[1] or width > PERSON_WIDTH:
        raise InputError(
            f"{where}: hull too large for one person ({extent:.2f} m high along {up}, "
            f"{width:.2f} m across; at most {PERSON_HEIGHT[1]} and {PERSON_WIDTH} m)"
        )
    cams = [c for c, _ in seen]
    ms = [m for _, m in seen]
    fields = [distance_field(c, m) for c, m in seen]
    refine_fields = fields
    if consistent:
        refine_fields = consistent_fields(cams, ms, hull_vertices, hull_faces, voxel_size)
    contours = [outer_contour(m) for m in ms]
    sizes = []
    for m in ms:
        rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
        sizes.append(max(rows[-1] - rows[0], cols[-1] - cols[0]) + 1.0)
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(len(hull_vertices), min(HULL_SAMPLE, len(hull_vertices)), False))
    return Observation(
        frame=frame,
        cameras=cams,
        masks=ms,
        fields=fields,
        refine_fields=refine_fields,
        contours=contours,
        sizes=np.asarray(sizes),
        hull_points=np.asarray(hull_vertices[pick], dtype=np.float64),
        hull_normals=np.asarray(hull_normals[pick], dtype=np.float64),
        hull_centroid=surface_centroid(hull_vertices, hull_faces),
        up=u,
        floor=floor,
        height=extent,
        voxel_size=float(voxel_size),
    )


@dataclass(frozen=True)
class Subject:
    """A rest-pose body to pose: vertices, faces, weights, joints.

    For the shape space, ``shape`` is the point it was made from; a known subject (a
    supplied or registered model, posed from its own reference pose) has ``shape`` None.
    """

    vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    joints: np.ndarray
    shape: Shape | None = None

    @property
    def mean_edge(self) -> float:
        """Mean edge length of the mesh, metres."""
        f = self.faces
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        return float(np.linalg.norm(self.vertices[e[:, 0]] - self.vertices[e[:, 1]], axis=1).mean())


def shape_subject(shape: Shape) -> Subject:
    """The tracking-resolution body of a shape as a :class:`Subject`."""
    body = shaped_body(shape, "track")
    return Subject(body.vertices, body.faces, body.weights, body.joints, shape)


def pose(subject: Subject, state: ArticulatedState) -> tuple[np.ndarray, np.ndarray]:
    """Posed vertices ``(V, 3)`` and joints ``(15, 3)`` of a subject, metres."""
    vertices, joints, _ = pose_articulated(subject.vertices, subject.weights, subject.joints, state)
    return vertices, joints


def thigh_front(upper: np.ndarray) -> np.ndarray | None:
    """Unit direction of a thigh's front, perpendicular to it in the sagittal plane.

    A knee bends toward the back of the thigh only: a shin may not point along this.
    It is the thigh turned 90 degrees forward about the body's left axis: ``FORWARD``
    for a thigh hanging down, ``UP`` for a thigh raised level in front (a squat, a knee
    lifted). None for a thigh along the left axis, where the sagittal plane is
    undefined.

    Parameters
    ----------
    upper : (3,) float
        Unit thigh direction in the body frame.

    Returns
    -------
    (3,) float or None
    """
    front = np.cross(upper, LEFT)
    norm = float(np.linalg.norm(front))
    return front / norm if norm > 0.1 else None


def body_axes(up: np.ndarray) -> np.ndarray:
    """World-from-body rotation for heading 0: the body's +Z onto ``up`` (minimal turn)."""
    return rotation_between(np.array([0.0, 0.0, 1.0]), up)


def heading_rotation(up: np.ndarray, heading: float) -> np.ndarray:
    """Rotation by ``heading`` radians about ``up``."""
    from perfcap.motion import axis_angle_matrix

    return axis_angle_matrix(up, heading)


def set_direction(
    state: ArticulatedState, rest_joints: np.ndarray, joint: int, child: int, direction
) -> ArticulatedState:
    """Turn the bone ``joint -> child`` to a world direction by the smallest rotation.

    The subtree of ``joint`` turns with it (children keep their local rotations).
    """
    _, glob = forward_kinematics(rest_joints, state.local_rotations, state.root_translation)
    rest_dir = rest_joints[child] - rest_joints[joint]
    turn = rotation_between(glob[joint] @ rest_dir, np.asarray(direction, dtype=np.float64))
    local = state.local_rotations.copy()
    parent = glob[PARENTS[joint]] if PARENTS[joint] >= 0 else np.eye(3)
    local[joint] = parent.T @ turn @ glob[joint]
    return ArticulatedState(local, state.root_translation)


#: Rest bend (radians) above which a knee's or elbow's hinge is the normal of the plane
#: its two rest bones span; a straighter rest limb takes the plane of its upper bone and
#: the body's forward direction.
HINGE_REST_BEND = np.deg2rad(15.0)


#: Bend (radians) below which :func:`aim_limb` takes the smallest rotations: the plane
#: of a nearly straight limb, and so the roll it gives the upper bone, is noise.
AIM_MIN_BEND = np.deg2rad(20.0)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


#: The joints of :data:`LIMBS`, (4, 3) int: upper, middle, end.
LIMB_JOINTS = np.array([[J[n] for n in chain] for chain in LIMBS])


def limb_hinges(rest_joints: np.ndarray) -> np.ndarray:
    """The flexion axes of the knees and elbows, rest frame, in :data:`LIMBS` order.

    Oriented so that turning the lower bone by a positive angle about one bends its limb
    the way it bends: an elbow toward the front, a knee toward the back. A limb bent at
    rest by :data:`HINGE_REST_BEND` or more (the built-in body's elbows, by about 45
    degrees) flexes in its own rest plane; a straighter one in the plane of its upper
    bone and the forward direction.

    Parameters
    ----------
    rest_joints : (15, 3) float, metres

    Returns
    -------
    (4, 3) float, unit rows
    """
    upper, middle, end = (rest_joints[LIMB_JOINTS[:, k]] for k in range(3))
    u = (middle - upper) / np.linalg.norm(middle - upper, axis=1, keepdims=True)
    f = (end - middle) / np.linalg.norm(end - middle, axis=1, keepdims=True)
    bend = np.cross(u, f)
    sin_bend = np.linalg.norm(bend, axis=1, keepdims=True)
    leg = np.array([chain[0].startswith("hip") for chain in LIMBS])[:, None]
    straight = np.where(leg, np.cross(FORWARD, u), np.cross(u, FORWARD))
    hinge = np.where(sin_bend >= np.sin(HINGE_REST_BEND), bend, straight)
    return hinge / np.linalg.norm(hinge, axis=1, keepdims=True)


def limb_bones(joints: np.ndarray, chain: tuple[str, str, str]) -> tuple[np.ndarray, np.ndarray]:
    """A limb's two bone vectors in a skeleton: upper -> middle and middle -> end, metres."""
    a, b, c = (J[n] for n in chain)
    return joints[b] - joints[a], joints[c] - joints[b]


def aim_limb(
    state: ArticulatedState,
    rest_joints: np.ndarray,
    chain: tuple[str, str, str],
    upper_dir: np.ndarray,
    lower_dir: np.ndarray,
) -> ArticulatedState:
    """Point a limb's two bones along world directions, its middle joint on its hinge.

    The upper joint (hip, shoulder) takes the rotation that points its bone along
    ``upper_dir`` with the limb's hinge (:func:`limb_hinges`) across the wanted bend, so
    the middle joint (knee, elbow) only flexes. Crossed arms roll each upper arm by
    50-65 degrees this way; :func:`set_direction` on each bone would swing the forearm
    sideways off its hinge instead. A limb bent less than :data:`AIM_MIN_BEND` takes
    the smallest rotations. The end joint keeps its local rotation.

    Parameters
    ----------
    state : ArticulatedState
    rest_joints : (15, 3) float, metres
    chain : (upper, middle, end) joint names, one of :data:`LIMBS`
    upper_dir, lower_dir : (3,) float
        World directions of the bones upper -> middle and middle -> end.

    Returns
    -------
    ArticulatedState
    """
    from perfcap.motion import axis_angle_matrix, frame_alignment

    a, b, c = (J[n] for n in chain)
    u1, f1 = _unit(np.asarray(upper_dir, float)), _unit(np.asarray(lower_dir, float))
    across = np.cross(u1, f1)
    sin_bend = float(np.linalg.norm(across))
    u0 = _unit(rest_joints[b] - rest_joints[a])
    f0 = _unit(rest_joints[c] - rest_joints[b])
    n0 = limb_hinges(rest_joints)[LIMBS.index(chain)]
    # A rest lower bone off the hinge's plane (the legs' few degrees of knock-knee) stays
    # that far off it: the hinge must make the same angle with the wanted lower bone.
    off_plane = float(n0 @ f0)
    if np.arcsin(min(sin_bend, 1.0)) < AIM_MIN_BEND or abs(off_plane) >= 0.5 * sin_bend:
        state = set_direction(state, rest_joints, a, b, u1)
        return set_direction(state, rest_joints, b, c, f1)
    in_plane = _unit(f1 - (f1 @ u1) * u1)
    tilt = np.arcsin(off_plane / sin_bend)
    n1 = np.cos(tilt) * across / sin_bend + np.sin(tilt) * in_plane
    _, glob = forward_kinematics(rest_joints, state.local_rotations, state.root_translation)
    ga = frame_alignment(u0, n0, u1, n1)  # rest bone onto u1, rest hinge onto n1
    # The flexion about n0 taking the rest lower bone onto the wanted one.
    target = ga.T @ f1
    p0, p1 = f0 - off_plane * n0, target - (target @ n0) * n0
    flex = np.arctan2(np.cross(p0, p1) @ n0, p0 @ p1)
    local = state.local_rotations.copy()
    parent = glob[PARENTS[a]] if PARENTS[a] >= 0 else np.eye(3)
    local[a] = parent.T @ ga
    local[b] = axis_angle_matrix(n0, flex)
    return ArticulatedState(local, state.root_translation)


def state_from_joints(rest_joints: np.ndarray, joints: np.ndarray) -> ArticulatedState:
    """A pose whose skeleton points every bone where ``joints`` do.

    Joints with several children (pelvis, neck) take the rotation best aligning their
    children's offsets (Kabsch); every other joint the smallest rotation, *from its
    parent's frame*, that points its bone the right way (no twist of its own; a leaf
    follows its parent). A rigidly moved skeleton gives back exactly that motion.

    Parameters
    ----------
    rest_joints, joints : (15, 3) float, metres

    Returns
    -------
    ArticulatedState
    """
    from perfcap.rotations import kabsch

    glob = np.tile(np.eye(3), (N_JOINTS, 1, 1))
    for j in range(N_JOINTS):  # parents first
        parent = glob[PARENTS[j]] if PARENTS[j] >= 0 else np.eye(3)
        kids = CHILDREN[j]
        if not kids:
            glob[j] = parent
            continue
        src = rest_joints[list(kids)] - rest_joints[j]
        dst = joints[list(kids)] - joints[j]
        if len(kids) > 1:
            glob[j] = kabsch(src, dst)
        else:
            glob[j] = rotation_between(parent @ src[0], dst[0]) @ parent
    local = glob.copy()
    for j in range(1, N_JOINTS):
        local[j] = glob[PARENTS[j]].T @ glob[j]
    return ArticulatedState(local, joints[0] - rest_joints[0])


def feet_on_floor(subject: Subject, state: ArticulatedState, obs: Observation) -> ArticulatedState:
    """Shift the pose along the up axis so that its lowest point is on the hull's floor."""
    vertices, _ = pose(subject, state)
    shift = (obs.floor - float(np.min(vertices @ obs.up))) * obs.up
    return ArticulatedState(state.local_rotations, state.root_translation + shift)


def centre_on_hull(subject: Subject, state: ArticulatedState, obs: Observation):
    """Shift the pose horizontally so that its surface centroid is over the hull's."""
    vertices, _ = pose(subject, state)
    offset = obs.hull_centroid - surface_centroid(vertices, subject.faces)
    offset -= (offset @ obs.up) * obs.up
    return ArticulatedState(state.local_rotations, state.root_translation + offset)


def pose_points(subject: Subject, state: ArticulatedState, index: np.ndarray) -> np.ndarray:
    """Posed positions of some of a subject's vertices, (n, 3) metres."""
    from perfcap.body import skin

    joints, glob = forward_kinematics(subject.joints, state.local_rotations, state.root_translation)
    return skin(subject.vertices[index], subject.weights[index], subject.joints, joints, glob)


def skinning_matrices(subject: Subject, state: ArticulatedState) -> tuple[np.ndarray, np.ndarray]:
    """Each vertex's linear blend skinning as an affine map, ``x = A_v r + b_v``.

    Returns
    -------
    A : (V, 3, 3) float64
        The weighted sum of the bones' rotations (not a rotation where weights blend).
    b : (V, 3) float64, metres
    """
    joints, glob = forward_kinematics(subject.joints, state.local_rotations, state.root_translation)
    offsets = joints - np.einsum("jab,jb->ja", glob, subject.joints)
    return np.einsum("vj,jab->vab", subject.weights, glob), subject.weights @ offsets


def unpose(
    subject: Subject, state: ArticulatedState, posed: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rest-pose vertices whose linear blend skinning by ``state`` gives ``posed``.

    Skinning is affine per vertex (:func:`skinning_matrices`); this solves it per vertex.

    Returns
    -------
    vertices : (V, 3) float64, metres
    joints : (15, 3) float64, metres
        The subject's rest joints (unchanged).
    """
    A, b = skinning_matrices(subject, state)
    rest = np.linalg.solve(A, (np.asarray(posed) - b)[:, :, None])[:, :, 0]
    return rest, subject.joints.copy()


def canonical_subject(
    vertices: np.ndarray, faces: np.ndarray, weights: np.ndarray, joints: np.ndarray
) -> tuple[Subject, np.ndarray, np.ndarray]:
    """A known body (any reference pose) turned into the search's canonical frame.

    The pose search assumes a rest body with +Z up and facing -Y (the shape space's
    convention). A reference model in any pose and world is turned about its pelvis so
    that its torso is in that frame: up from the pelvis to the neck, left from the right
    hip to the left.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    faces : (F, 3) int
    weights : (V, 15) float
    joints : (15, 3) float, metres

    Returns
    -------
    subject : Subject
        The turned body (``shape`` None).
    rotation : (3, 3) float
        World-from-canonical rotation (about ``origin``).
    origin : (3,) float, metres
        The pelvis.
    """
    up = joints[J["neck"]] - joints[J["pelvis"]]
    left = joints[J["hip_l"]] - joints[J["hip_r"]]
    up /= np.linalg.norm(up)
    left -= (left @ up) * up
    left /= np.linalg.norm(left)
    back = np.cross(up, left)  # the canonical body: left +X, back +Y, up +Z (right-handed)
    rotation = np.column_stack([left, back, up])
    origin = joints[J["pelvis"]].copy()
    v = (np.asarray(vertices) - origin) @ rotation
    j = (np.asarray(joints) - origin) @ rotation
    return Subject(v, np.asarray(faces), np.asarray(weights), j, None), rotation, origin


def moved_onto(subject: Subject, joints: np.ndarray, obs: Observation) -> ArticulatedState:
    """A pose with the bones of ``joints``, knees and elbows on their hinges
    (:func:`aim_limb`), moved horizontally so that its surface centroid is over the
    hull's (the starting guess of a later or lost frame)."""
    state = state_from_joints(subject.joints, joints)
    for chain in LIMBS:
        state = aim_limb(state, subject.joints, chain, *limb_bones(joints, chain))
    return centre_on_hull(subject, state, obs)
