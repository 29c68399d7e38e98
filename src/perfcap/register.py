"""First-frame registration: the built-in body fitted to one frame's hull and silhouettes.

A recording comes with calibration and silhouettes only; tracking needs a rigged model
registered to the first frame. This module makes one from the shape space of
:mod:`perfcap.shape`, with no keypoints and no user input, in four steps:

1. **Initialisation** (:func:`observe`). The up axis comes from the dataset; the floor,
   the height and the horizontal centre of the subject from the visual hull; a first
   stature is the hull's height, clipped to :data:`STATURE_GUESS`.
2. **Pose search** (:func:`search_pose`), scored against the silhouettes at a resolution
   where one model edge is about a pixel (:func:`search_views`): the model is splatted
   into every view and the mean silhouette overlap error is the score. Root hypotheses
   (headings every 30 degrees, torso pitches 0/45/90 degrees, legs plumb, arms at rest)
   are ranked; for the best few, each limb's two bones are set in turn to each of 26
   directions (coordinate descent, legs first, two rounds). The feet rest on the floor
   (the lowest ankle at its rest height) whenever a leg moves. Front and back, which
   symmetric rings of cameras barely tell apart, stay separate hypotheses up to the fit.
3. **Pose and shape fit** (:func:`fit_pose_shape`): Gauss-Newton with Levenberg-Marquardt
   damping on the 48 pose unknowns of :mod:`perfcap.articulated` and the shape parameters
   (stature, the eight length scales, gender, muscle, weight), coarse to fine (root and
   torso first, limbs next, shape last). The silhouettes dominate, two-sided: model rim
   vertices outside an observed silhouette are pulled in (the tracker's silhouette term,
   :func:`perfcap.silhouette.outside_residuals`) and observed contour that the model
   leaves uncovered pulls the model's outline out
   (:func:`perfcap.silhouette.uncovered_residuals`). The hull, always too fat, adds a
   weak point-to-plane term that fades over the iterations; priors keep the shape near
   MakeHuman's average and the limbs untwisted.
4. **Free-form refinement** (:func:`refine_surface`): a smooth displacement of every
   vertex toward the same two-sided silhouette residuals (Laplacian smoothness, sparse
   least squares), so that loose clothes, a skirt or hair become the subject's shape.
   The skinning weights stay those of the body.

The result (:class:`Registration`) is a reference model in the first frame's pose
(tracking mesh, 15 joints, skinning weights), its rest-pose version, the fitted shape and
pose, and its silhouette overlap per view. :func:`register_pose` is the pose-only variant
(known subject) used to recover a frame whose tracking was lost.

Failures that leave nothing plausible to fit are :class:`perfcap.errors.InputError` with
one line naming the frame and what failed (fewer than 3 views see the subject, a hull
too small or too large for a person, no pose explaining the silhouettes).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from perfcap.articulated import (
    N_UNKNOWNS,
    ArticulatedState,
    apply_update,
    pose_articulated,
    rest_articulated_state,
    vertex_normals,
)
from perfcap.body import forward_kinematics
from perfcap.cameras import Camera
from perfcap.errors import InputError
from perfcap.motion import rotation_between
from perfcap.rotations import log_so3
from perfcap.shape import PARAMETER_RANGES, SEGMENTS, Shape, shaped_body
from perfcap.silhouette import (
    distance_field,
    outer_contour,
    outside_residuals,
    uncovered_residuals,
)
from perfcap.skeleton import CHILDREN, JOINT_NAMES, N_JOINTS, PARENTS, PART_JOINTS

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

SHAPE_FIT: tuple[str, ...] = ("stature", *SEGMENTS, "gender", "muscle", "weight")
"""Shape parameters the fit adjusts, in the order of its unknowns."""

SHAPE_SIGMA: dict[str, float] = {
    "stature": 0.3,
    **{name: 0.08 for name in SEGMENTS},
    "gender": 0.35,
    "muscle": 0.35,
    "weight": 0.35,
}
"""Prior standard deviation of each fitted shape parameter about MakeHuman's average."""

SHAPE_STEP: dict[str, float] = {"stature": 1e-3, **{n: 1e-3 for n in SEGMENTS}}
"""Finite-difference steps of the shape Jacobian (others: 1e-2)."""


# --------------------------------------------------------------------------- options


@dataclass(frozen=True)
class RegisterOptions:
    """Settings of a registration (config section ``register``, config/README.md).

    Attributes
    ----------
    search_px_per_edge : float
        Search images are scaled so that one mean model edge spans this many pixels.
    headings : int
        Root headings tried, evenly spaced.
    pitches : tuple of float, degrees
        Forward torso pitches tried.
    hypotheses : int
        Root hypotheses given the limb search.
    fits : int
        Best searched poses given the continuous fit (each with its front-back flip).
    rounds : int
        Coordinate-descent rounds over the limbs.
    iterations : int
        Gauss-Newton iterations of the pose and shape fit.
    lambda_hull : float
        Weight of the hull term at the start of the fit (it fades to a tenth).
    silhouette_px : float
        Cauchy scale of the silhouette residuals, pixels.
    gate : float
        Largest distance paired by the uncovered-contour term, as a fraction of the
        median silhouette size (pixels of the larger side of its box).
    uncovered_weight : float
        Weight of the uncovered-contour term in the pose and shape fit, relative to the
        outside term (the refinement weighs both alike): loose clothes fill the
        silhouettes, and at full weight they inflate the body's girth everywhere.
    twist : float
        Weight of the prior against twisting a limb about its bone, m^2 per rad^2 (the
        data terms are mean squared contour distances in m^2).
    shape_prior : float
        Weight of the shape prior, m^2 per squared prior standard deviation.
    limits : float
        Weight of the joint-limit prior (:func:`limit_violations`), m^2 per unit of
        violation squared.
    shape : bool
        Fit the shape (False: keep the subject's, pose only).
    refine_iterations : int
        Free-form refinement passes (0: none).
    smoothness : float
        Weight of the Laplacian smoothness of the refinement's displacement, relative
        to the data.
    max_overlap : float, percent
        A best fit with a larger mean overlap error is no plausible registration.
    seed : int
        Seed of the hull subsample.
    """

    search_px_per_edge: float = 1.0
    headings: int = 12
    pitches: tuple[float, ...] = (0.0, 20.0, 40.0, 60.0, 80.0)
    hypotheses: int = 3
    fits: int = 3
    rounds: int = 2
    iterations: int = 15
    lambda_hull: float = 1.0
    silhouette_px: float = 2.0
    gate: float = 0.15
    uncovered_weight: float = 0.5
    twist: float = 2.5e-5
    shape_prior: float = 4e-6
    limits: float = 1e-3
    shape: bool = True
    refine_iterations: int = 4
    smoothness: float = 4.0
    max_overlap: float = 25.0
    seed: int = 0


# --------------------------------------------------------------------------- observation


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


# --------------------------------------------------------------------------- subject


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


# --------------------------------------------------------------------------- pose edits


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


def root_hypothesis(
    subject: Subject, obs: Observation, heading: float, pitch: float, drop: float = 0.0
) -> ArticulatedState:
    """The subject at a heading and torso pitch (radians), legs plumb, arms at rest, feet
    on the floor, centred over the hull, then lowered by ``drop`` times its pelvis
    height (a crouch, whose legs the limb search bends)."""
    from perfcap.motion import axis_angle_matrix

    world = heading_rotation(obs.up, heading) @ body_axes(obs.up)
    tilt = axis_angle_matrix(np.array([1.0, 0.0, 0.0]), pitch)  # about the body's left
    state = rest_articulated_state()
    local = state.local_rotations
    local[0] = world @ tilt
    state = ArticulatedState(local, np.zeros(3))
    down = -obs.up
    for hip, knee, _ in LIMBS[:2]:
        state = set_direction(state, subject.joints, J[hip], J[knee], down)
    state = flat_feet(subject, state, obs, heading)
    state = feet_on_floor(subject, state, obs)
    _, joints = pose(subject, state)
    lower = drop * float(joints[J["pelvis"]] @ obs.up - obs.floor) * obs.up
    state = ArticulatedState(state.local_rotations, state.root_translation - lower)
    return centre_on_hull(subject, state, obs)


def core_vertices(subject: Subject) -> np.ndarray:
    """Vertices skinned mostly to the torso and head (pelvis, neck, head joints)."""
    idx = [J["pelvis"], J["neck"], J["head"]]
    return np.flatnonzero(subject.weights[:, idx].sum(axis=1) >= 0.5)


# --------------------------------------------------------------------------- collisions


def _segments() -> tuple[np.ndarray, np.ndarray]:
    """Bones as (joint, child) pairs, one per part, and the pairs of bones that are not
    attached to each other (they share no joint and neither starts at the other's
    parent joint: a thigh is attached to the torso, an upper arm to the neck and head)
    and so may not pass through each other."""
    bones = []
    for j in PART_JOINTS:
        kids = CHILDREN[j]
        # Torso: pelvis -> neck; head: neck -> head; limbs: their one child.
        child = J["neck"] if j == J["pelvis"] else (J["head"] if j == J["neck"] else kids[0])
        bones.append((j, child))
    bones = np.asarray(bones)

    def attached(a: np.ndarray, b: np.ndarray) -> bool:
        return bool(set(a) & set(b)) or PARENTS[a[0]] == b[0] or PARENTS[b[0]] == a[0]

    pairs = [
        (a, b)
        for a in range(len(bones))
        for b in range(a + 1, len(bones))
        if not attached(bones[a], bones[b])
    ]
    return bones, np.asarray(pairs)


BONES, BONE_PAIRS = _segments()


def bone_radii(subject: Subject) -> np.ndarray:
    """Median distance of each part's vertices to its bone, (10,) metres."""
    from perfcap.skeleton import parts_from_weights

    labels = parts_from_weights(subject.weights)
    radii = np.zeros(len(BONES))
    for k, (a, b) in enumerate(BONES):
        v = subject.vertices[labels == a]
        if len(v) == 0:
            continue
        p, q = subject.joints[a], subject.joints[b]
        t = np.clip((v - p) @ (q - p) / max(float((q - p) @ (q - p)), 1e-12), 0.0, 1.0)
        radii[k] = float(np.median(np.linalg.norm(v - p - t[:, None] * (q - p), axis=1)))
    return radii


def segment_distances(p1, q1, p2, q2) -> np.ndarray:
    """Distances between segments ``[p1, q1]`` and ``[p2, q2]``, row by row, (n,)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    denom = np.maximum(a * e - b * b, 1e-12)
    s = np.clip((b * f - c * e) / denom, 0.0, 1.0)
    t = (b * s + f) / np.maximum(e, 1e-12)
    # Clamp t and recompute s where t left [0, 1].
    t_c = np.clip(t, 0.0, 1.0)
    s = np.where(t != t_c, np.clip((t_c * b - c) / np.maximum(a, 1e-12), 0.0, 1.0), s)
    diff = p1 + s[:, None] * d1 - p2 - t_c[:, None] * d2
    return np.linalg.norm(diff, axis=1)


def interpenetration(joints: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """How deeply non-adjacent bones pass into each other, per bone pair.

    Returns ``max(0, 1 - d / (r_a + r_b))`` for each pair of :data:`BONE_PAIRS` (``d`` the
    distance between the two bone segments): 0 when they are apart, 1 when they cross.
    """
    a, b = BONES[BONE_PAIRS[:, 0]], BONES[BONE_PAIRS[:, 1]]
    d = segment_distances(joints[a[:, 0]], joints[a[:, 1]], joints[b[:, 0]], joints[b[:, 1]])
    # Flesh is soft and radii are medians: only a clear overlap counts.
    reach = COLLISION_REACH * (radii[BONE_PAIRS[:, 0]] + radii[BONE_PAIRS[:, 1]])
    return np.maximum(0.0, 1.0 - d / np.maximum(reach, 1e-9))


#: Fraction of the two radii closer than which two bones count as interpenetrating.
COLLISION_REACH = 0.8

#: Weight of a full crossing of two bones in the search score (a fraction of overlap).
COLLISION_SCORE = 0.5


# --------------------------------------------------------------------------- search


@dataclass(frozen=True)
class SearchView:
    """One view at search resolution: a scaled camera and its silhouette."""

    camera: Camera
    mask: np.ndarray
    area: int
    metres_per_px: float = 0.0


def scaled_camera(camera: Camera, scale: float) -> Camera:
    """The camera with its image resampled by ``scale`` (pixel centres kept aligned)."""
    K = camera.K.copy()
    K[:2, :2] *= scale
    K[:2, 2] = (K[:2, 2] + 0.5) * scale - 0.5
    width = max(int(round(camera.width * scale)), 1)
    height = max(int(round(camera.height * scale)), 1)
    return replace(camera, K=K, width=width, height=height)


def search_views(obs: Observation, mean_edge: float, px_per_edge: float) -> list[SearchView]:
    """Every view scaled so that one model edge at the subject spans ``px_per_edge`` px."""
    import cv2

    views = []
    for camera, mask in zip(obs.cameras, obs.masks, strict=True):
        depth = float(camera.to_camera(obs.hull_centroid[None])[0, 2])
        focal = float(np.sqrt(abs(np.linalg.det(camera.K[:2, :2]))))
        scale = min(1.0, px_per_edge * depth / (mean_edge * focal))
        small = scaled_camera(camera, scale)
        resized = cv2.resize(
            mask.astype(np.float32), (small.width, small.height), interpolation=cv2.INTER_AREA
        )
        m = resized > 0.5
        metres = depth / (focal * scale)
        views.append(SearchView(small, m, max(int(m.sum()), 1), metres))
    return views


def splat(camera: Camera, points: np.ndarray) -> np.ndarray:
    """A silhouette from projected surface points: one pixel each, then a 3x3 closing.

    At search resolution neighbouring vertices project at most about a pixel apart, so
    the closing fills the mesh's interior without widening its outline.
    """
    import cv2

    pixels, depth = camera.project(points)
    ij = np.rint(pixels).astype(np.intp)
    ok = (depth > 0) & (ij[:, 0] >= 0) & (ij[:, 1] >= 0)
    ok &= (ij[:, 0] < camera.width) & (ij[:, 1] < camera.height)
    mask = np.zeros((camera.height, camera.width), np.uint8)
    mask[ij[ok, 1], ij[ok, 0]] = 1
    return cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)).astype(bool)


def search_score(views: list[SearchView], vertices: np.ndarray, joints=None, radii=None) -> float:
    """Mean silhouette overlap error (fraction) of splatted vertices over the views, plus
    :data:`COLLISION_SCORE` per squared bone interpenetration when ``joints`` are given
    (legs crossed through each other explain a walking silhouette almost as well)."""
    total = 0.0
    for view in views:
        total += np.count_nonzero(splat(view.camera, vertices) ^ view.mask) / view.area
    score = total / len(views)
    if joints is not None:
        score += COLLISION_SCORE * float(np.sum(interpenetration(joints, radii) ** 2))
    return score


@dataclass(frozen=True)
class Hypothesis:
    """A searched pose and its score (lower is better)."""

    state: ArticulatedState
    score: float
    heading: float
    pitch: float


def flat_feet(
    subject: Subject, state: ArticulatedState, obs: Observation, heading: float
) -> ArticulatedState:
    """Keep both feet flat and pointing along the heading (their rest orientation).

    The silhouettes hardly show an ankle's angle at search resolution, and a foot that
    follows a tilted shin would put its toes through the floor.
    """
    world = heading_rotation(obs.up, heading) @ body_axes(obs.up)
    _, glob = forward_kinematics(subject.joints, state.local_rotations, state.root_translation)
    local = state.local_rotations.copy()
    for ankle in (J["ankle_l"], J["ankle_r"]):
        local[ankle] = glob[PARENTS[ankle]].T @ world
    return ArticulatedState(local, state.root_translation)


def _moved_root(state: ArticulatedState, offset=None, turn=None) -> ArticulatedState:
    """The pose translated by ``offset`` (metres) and/or turned by ``turn`` about the root."""
    local = state.local_rotations.copy()
    t = state.root_translation.copy()
    if offset is not None:
        t = t + offset
    if turn is not None:
        local[0] = turn @ local[0]
    return ArticulatedState(local, t)


def swap_limbs(
    subject: Subject, state: ArticulatedState, left: tuple, right: tuple
) -> ArticulatedState:
    """The pose with two limbs' bone directions exchanged (each keeps its own root)."""
    _, glob = forward_kinematics(subject.joints, state.local_rotations, state.root_translation)
    directions = {}
    for chain in (left, right):
        for joint, child in zip(chain[:2], chain[1:], strict=True):
            directions[joint] = glob[J[joint]] @ (
                subject.joints[J[child]] - subject.joints[J[joint]]
            )
    for a, b in ((left, right), (right, left)):
        for k, (joint, child) in enumerate(zip(a[:2], a[1:], strict=True)):
            state = set_direction(state, subject.joints, J[joint], J[child], directions[b[k]])
    return state


#: Root steps of the pose search: translations (metres) and turns (degrees).
ROOT_STEPS = (0.08, 0.04, 0.02, 0.01)
ROOT_TURNS = (15.0, 7.5)


def fibonacci_directions(n: int) -> np.ndarray:
    """``n`` nearly evenly spread unit vectors (a Fibonacci sphere), (n, 3)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5.0**0.5) * k
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


#: Candidate bone directions of the limb search (about 16 degrees apart).
FINE_DIRECTIONS = fibonacci_directions(160)

#: Body-frame axes of the rest pose: the subject's left, forward and up.
LEFT, FORWARD, UP = np.array([1.0, 0, 0]), np.array([0, -1.0, 0]), np.array([0, 0, 1.0])

#: Upper bones kept for their lower bones' search, per limb.
UPPER_KEEP = 4


def plausible_upper(d: np.ndarray, leg: bool, side: float) -> np.ndarray:
    """Which body-frame directions an upper arm or thigh can take (generous limits).

    ``side`` is +1 for the left limb, -1 for the right. Thighs: hip flexion to about 125
    degrees, extension to about 35, adduction to about 20; upper arms: anywhere but far
    behind the back or across the body.
    """
    lateral = side * (d @ LEFT)
    if leg:
        return (d @ UP <= 0.6) & (lateral >= -0.35) & (d @ FORWARD >= -0.6)
    return (lateral >= -0.6) & (d @ FORWARD >= -0.75)


def plausible_lower(upper: np.ndarray, d: np.ndarray, leg: bool) -> np.ndarray:
    """Which directions ``d`` (body frame, (n, 3)) the lower bone can take after an
    upper bone ``upper`` (3,): bent at most 150 degrees; a knee only backwards and
    within 30 degrees of the leg's sagittal plane."""
    ok = d @ upper >= np.cos(np.deg2rad(150.0))
    if leg:
        fwd = FORWARD - (FORWARD @ upper) * upper
        side = LEFT - (LEFT @ upper) * upper
        if np.linalg.norm(fwd) > 0.1:
            ok &= d @ (fwd / np.linalg.norm(fwd)) <= 0.25
        if np.linalg.norm(side) > 0.1:
            ok &= np.abs(d @ (side / np.linalg.norm(side))) <= 0.5
    return ok


def limb_poses(
    subject: Subject,
    state: ArticulatedState,
    chain: tuple[str, str, str],
    upper: np.ndarray,
    lower: np.ndarray,
    foot_frame: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Global rotations of one limb for many pairs of world bone directions.

    Parameters
    ----------
    subject, state : the current pose
    chain : (joint, middle, end) names
    upper : (C, 3) float
        Directions of the bone joint -> middle.
    lower : (C, 3) float or None
        Directions of the bone middle -> end; None turns it with the upper bone (the
        limb's bend kept).
    foot_frame : (3, 3) float or None
        Global rotation of the end joint (flat feet); None keeps the end's local rotation.

    Returns
    -------
    glob : (C, 3, 3, 3) float
        Global rotations of the three chain joints per candidate.
    joints : (C, 3, 3) float, metres
        Their positions.
    """
    a, b, c = (J[n] for n in chain)
    rest = subject.joints
    joints, glob = forward_kinematics(rest, state.local_rotations, state.root_translation)
    ra = glob[a] @ (rest[b] - rest[a])
    R1 = rotation_between(np.broadcast_to(ra, upper.shape), upper)
    Ga = R1 @ glob[a]
    Gb = R1 @ glob[b]
    if lower is not None:
        rb = np.einsum("cij,j->ci", Gb, rest[c] - rest[b])
        Gb = rotation_between(rb, lower) @ Gb
    Gc = (
        np.broadcast_to(foot_frame, Gb.shape)
        if foot_frame is not None
        else Gb @ state.local_rotations[c]
    )
    pa = np.broadcast_to(joints[a], upper.shape)
    pb = pa + np.einsum("cij,j->ci", Ga, rest[b] - rest[a])
    pc = pb + np.einsum("cij,j->ci", Gb, rest[c] - rest[b])
    return np.stack([Ga, Gb, Gc], axis=1), np.stack([pa, pb, pc], axis=1)


#: Vertices of a limb drawn per candidate by the batch scores at search resolution.
LIMB_POINTS = 400

#: Resolution (relative to the search views) of the coarse rankings: root hypotheses
#: and the limb search's first pass.
COARSE_SCALE = 0.5


def stamp(pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The four pixels around each sub-pixel position (a 2x2 stamp), as (u, v) integers.

    Returns ``(u, v)`` arrays of shape ``(4 n,)``: a point cloud whose neighbours are at
    most about two pixels apart draws a solid region without a closing.
    """
    base = np.floor(pixels).astype(np.intp)
    u = np.concatenate([base[:, 0], base[:, 0] + 1, base[:, 0], base[:, 0] + 1])
    v = np.concatenate([base[:, 1], base[:, 1], base[:, 1] + 1, base[:, 1] + 1])
    return u, v


class BatchScore:
    """Silhouette scores of many point sets at once against the search views.

    Points are drawn as 2x2 stamps (:func:`stamp`) and compared with the silhouette
    dilated by the same stamp, inside a crop around the silhouette, so that one
    vectorised pass per view scores every candidate; thin limbs stay a few pixels wide.

    Parameters
    ----------
    views : list of SearchView
    base : (n, 3) float, optional
        Points drawn under every candidate (the part of the body that does not move).
    reach : float, metres
        How far from the silhouette a candidate may draw and still be counted: the crop
        is the silhouette's box grown by this much at the subject's depth.
    scale : float
        Resolution relative to the search views (0.5 for coarse rankings).
    """

    def __init__(
        self,
        views: list[SearchView],
        base: np.ndarray | None = None,
        reach: float = 1.0,
        scale: float = 1.0,
    ):
        import cv2

        self.views, self.crops, self.masks, self.bases, self.areas = [], [], [], [], []
        for view in views:
            cam = view.camera if scale == 1.0 else scaled_camera(view.camera, scale)
            mask = view.mask
            if scale != 1.0:
                small = cv2.resize(
                    mask.astype(np.float32), (cam.width, cam.height), interpolation=cv2.INTER_AREA
                )
                mask = small > 0.5
            grown = cv2.dilate(mask.astype(np.uint8), np.ones((2, 2), np.uint8), anchor=(0, 0))
            grown = grown.astype(bool)
            rows, cols = np.flatnonzero(grown.any(axis=1)), np.flatnonzero(grown.any(axis=0))
            pad = int(np.ceil(reach * scale / max(view.metres_per_px, 1e-9)))
            y0, y1 = max(rows[0] - pad, 0), min(rows[-1] + pad + 2, cam.height)
            x0, x1 = max(cols[0] - pad, 0), min(cols[-1] + pad + 2, cam.width)
            self.views.append(cam)
            self.crops.append((x0, y0, x1 - x0, y1 - y0))
            self.masks.append(grown[y0:y1, x0:x1].ravel())
            self.areas.append(max(int(grown.sum()), 1))
            drawn = np.zeros((y1 - y0) * (x1 - x0), bool)
            if base is not None:
                drawn = self._draw(len(self.crops) - 1, base[None])[0]
            self.bases.append(drawn)

    def _draw(self, k: int, points: np.ndarray) -> np.ndarray:
        """Stamp-drawn crops of ``(C, n, 3)`` points in view ``k``, ``(C, h * w)`` bool."""
        x0, y0, w, h = self.crops[k]
        C, n, _ = points.shape
        pixels, depth = self.views[k].project(points.reshape(-1, 3))
        u = np.floor(pixels[:, 0]).astype(np.intp) - x0
        v = np.floor(pixels[:, 1]).astype(np.intp) - y0
        # One pixel per point in a frame one pixel larger, then the 2x2 stamp as two
        # shifted ORs (cheaper than four writes per point).
        W, H = w + 1, h + 1
        ok = (depth > 0) & (u >= -1) & (v >= -1) & (u < w) & (v < h)
        flat = np.zeros(C * H * W, bool)
        cand = np.repeat(np.arange(C), n)[ok]
        flat[cand * (H * W) + (v[ok] + 1) * W + (u[ok] + 1)] = True
        grid = flat.reshape(C, H, W)
        grid[:, 1:, :] |= grid[:, :-1, :]
        grid[:, :, 1:] |= grid[:, :, :-1]
        return np.ascontiguousarray(grid[:, 1:, 1:]).reshape(C, h * w)

    def scores(self, points: np.ndarray, chunk: int = 256) -> np.ndarray:
        """Mean overlap error (fraction) of each candidate's points, ``(C, n, 3) -> (C,)``.

        Points drawn outside a crop are not counted (the crops reach far enough that
        no plausible candidate leaves them).
        """
        C = len(points)
        total = np.zeros(C)
        for start in range(0, C, chunk):
            pts = points[start : start + chunk]
            for k in range(len(self.views)):
                drawn = self._draw(k, pts) | self.bases[k][None]
                total[start : start + len(pts)] += (
                    np.count_nonzero(drawn ^ self.masks[k][None], axis=1) / self.areas[k]
                )
        return total / len(self.views)


class LimbSearch:
    """Scores many configurations of one limb at once against the search views.

    Vertices skinned to none of the limb's joints do not move with it: they are
    splatted once (:class:`BatchScore`'s base), and each candidate only adds the limb's
    own vertices, plus the limb's interpenetration with the other bones.
    """

    def __init__(self, subject: Subject, state: ArticulatedState, views, chain, scale: float = 1.0):
        idx = [J[n] for n in chain]
        W = subject.weights
        moving = np.flatnonzero(W[:, idx].sum(axis=1) > 0)
        still = np.setdiff1d(np.arange(len(W)), moving)
        # A limb spans a few pixels across at this scale: a few hundred of its vertices
        # draw it as well as all of them.
        moving = moving[:: max(1, int(len(moving) // (LIMB_POINTS * scale)))]
        posed, _ = pose(subject, state)
        self.batch = BatchScore(views, posed[still], scale=scale)
        # Fixed part of the moving vertices: what the joints outside the chain contribute.
        joints, glob = forward_kinematics(
            subject.joints, state.local_rotations, state.root_translation
        )
        v0 = subject.vertices[moving]
        w = W[moving].copy()
        self.w_chain = w[:, idx]
        w[:, idx] = 0.0
        offsets = joints - np.einsum("jab,jb->ja", glob, subject.joints)
        rotated = np.einsum("jab,vb->vja", glob, v0)
        self.fixed = np.einsum("vj,vja->va", w, rotated + offsets[None])
        self.local = v0[None] - subject.joints[idx][:, None]  # (3, n, 3)
        # Bone pairs that involve this limb, for the interpenetration penalty.
        self.joints, self.idx = joints, idx
        self.radii = bone_radii(subject)
        mine = [k for k, (a, _) in enumerate(BONES) if a in idx]
        self.pairs = np.flatnonzero(np.isin(BONE_PAIRS, mine).any(axis=1))

    def vertices(self, glob: np.ndarray, joints: np.ndarray) -> np.ndarray:
        """Moving vertices per candidate, (C, n, 3): the chain's share of the skinning."""
        # (C, 3, 3, 3) @ (3, 3, n): every chain joint's rotation applied to its offsets.
        moved = np.matmul(glob, self.local.transpose(0, 2, 1)[None]).transpose(0, 1, 3, 2)
        moved = moved + joints[:, :, None, :]
        return self.fixed[None] + np.einsum("nk,ckna->cna", self.w_chain, moved)

    def scores(self, glob: np.ndarray, joints: np.ndarray) -> np.ndarray:
        """Score of each candidate (overlap fraction plus interpenetration), (C,)."""
        overlap = self.batch.scores(self.vertices(glob, joints))
        return overlap + COLLISION_SCORE * self.collisions(joints)

    def collisions(self, chain_joints: np.ndarray) -> np.ndarray:
        """Sum of squared interpenetrations of the limb with the other bones, (C,)."""
        C = len(chain_joints)
        all_joints = np.broadcast_to(self.joints, (C, N_JOINTS, 3)).copy()
        all_joints[:, self.idx] = chain_joints
        pairs = BONE_PAIRS[self.pairs]
        a, b = BONES[pairs[:, 0]], BONES[pairs[:, 1]]
        d = segment_distances(
            all_joints[:, a[:, 0]].reshape(-1, 3),
            all_joints[:, a[:, 1]].reshape(-1, 3),
            all_joints[:, b[:, 0]].reshape(-1, 3),
            all_joints[:, b[:, 1]].reshape(-1, 3),
        ).reshape(C, len(pairs))
        reach = COLLISION_REACH * (self.radii[pairs[:, 0]] + self.radii[pairs[:, 1]])
        depth = np.maximum(0.0, 1.0 - d / np.maximum(reach, 1e-9))
        return np.sum(depth**2, axis=1)


def best_limb(
    subject: Subject,
    state: ArticulatedState,
    views: list[SearchView],
    chain: tuple[str, str, str],
    obs: Observation,
    heading: float,
    foot: np.ndarray,
) -> ArticulatedState:
    """The pose with one limb set to its best-scoring plausible configuration.

    Two passes over :data:`FINE_DIRECTIONS` (body frame of the torso): the upper bone in
    every plausible direction, with the limb's bend kept and with the limb straight,
    then, for the best :data:`UPPER_KEEP` of those, the lower bone in every plausible
    direction.
    """
    leg = chain[0].startswith("hip")
    side = 1.0 if chain[0].endswith("_l") else -1.0
    torso = state.local_rotations[0]
    coarse = LimbSearch(subject, state, views, chain, scale=COARSE_SCALE)
    search = LimbSearch(subject, state, views, chain)
    fixed_foot = foot if leg else None
    ups = FINE_DIRECTIONS[plausible_upper(FINE_DIRECTIONS, leg, side)]
    # Each upper direction with the limb's bend kept and with the limb straight: a bend
    # carried over from a wrong pose would hide the right upper direction.
    world = ups @ torso.T
    glob, joints = limb_poses(subject, state, chain, world, None, fixed_foot)
    kept = coarse.scores(glob, joints)
    glob, joints = limb_poses(subject, state, chain, world, world, fixed_foot)
    straight = coarse.scores(glob, joints)
    order = np.argsort(np.minimum(kept, straight))[:UPPER_KEEP]
    uppers, lowers = [], []
    for k in order:
        lo = FINE_DIRECTIONS[plausible_lower(ups[k], FINE_DIRECTIONS, leg)]
        uppers.append(np.repeat(ups[k][None], len(lo), axis=0))
        lowers.append(lo)
    uppers, lowers = np.concatenate(uppers) @ torso.T, np.concatenate(lowers) @ torso.T
    glob, joints = limb_poses(subject, state, chain, uppers, lowers, fixed_foot)
    k = int(np.argmin(search.scores(glob, joints)))
    trial = set_direction(state, subject.joints, J[chain[0]], J[chain[1]], uppers[k])
    trial = set_direction(trial, subject.joints, J[chain[1]], J[chain[2]], lowers[k])
    if leg:
        trial = feet_on_floor(subject, flat_feet(subject, trial, obs, heading), obs)
    return trial


def refine_root(
    subject: Subject,
    batch: BatchScore,
    hypothesis: Hypothesis,
    points: np.ndarray,
    steps: int = 8,
) -> Hypothesis:
    """Steepest descent of the root alone, scoring the vertices ``points`` only.

    Every step scores, in one batch, the root translations of :data:`ROOT_STEPS` along
    the six axis directions and the turns of :data:`ROOT_TURNS` about the three axes
    through the pelvis (rigid moves of the posed points, no re-posing), and takes the
    best while it improves.
    """
    from perfcap.motion import axis_angle_matrix

    state = hypothesis.state
    _, joints, _ = pose_articulated(
        subject.vertices[:1], subject.weights[:1], subject.joints, state
    )
    pelvis = joints[J["pelvis"]]
    cloud = pose_points(subject, state, points)
    best = float(batch.scores(cloud[None])[0])
    axes = np.vstack([np.eye(3), -np.eye(3)])
    offsets = np.array([step * d for step in ROOT_STEPS for d in axes])
    turns = np.array([axis_angle_matrix(d, np.deg2rad(a)) for a in ROOT_TURNS for d in axes])
    for _ in range(steps):
        centred = cloud - pelvis
        candidates = np.concatenate(
            [cloud[None] + offsets[:, None], pelvis + np.einsum("kab,nb->kna", turns, centred)]
        )
        scores = batch.scores(candidates)
        k = int(np.argmin(scores))
        if scores[k] >= best - 1e-6:
            break
        best = float(scores[k])
        cloud = candidates[k]
        if k < len(offsets):
            state = _moved_root(state, offset=offsets[k])
            pelvis = pelvis + offsets[k]
        else:
            state = _moved_root(state, turn=turns[k - len(offsets)])
    return replace(hypothesis, state=state, score=best)


def search_limbs(
    subject: Subject,
    obs: Observation,
    views: list[SearchView],
    hypothesis: Hypothesis,
    rounds: int,
) -> Hypothesis:
    """Coordinate descent over root position, root orientation and the limbs.

    Each round tries, limb by limb, its best plausible configuration
    (:func:`best_limb`, feet kept flat), then the exchange of the two legs and of
    the two arms, then root translations along the six axis directions (8, 4, 2, 1 cm)
    and root turns about the three axes (15 and 7.5 degrees). A candidate replaces the pose when it
    lowers the score (:func:`search_score`, bone interpenetration included).
    """
    from perfcap.motion import axis_angle_matrix

    state, best = hypothesis.state, hypothesis.score
    radii = bone_radii(subject)

    def consider(trial: ArticulatedState) -> bool:
        nonlocal state, best
        score = search_score(views, *pose(subject, trial), radii)
        if score < best - 1e-6:
            state, best = trial, score
            return True
        return False

    axes = np.vstack([np.eye(3), -np.eye(3)])
    foot = heading_rotation(obs.up, hypothesis.heading) @ body_axes(obs.up)
    for _ in range(rounds):
        improved = False
        for chain in LIMBS:
            trial = best_limb(subject, state, views, chain, obs, hypothesis.heading, foot)
            improved |= consider(trial)
        # One limb at a time cannot exchange the two legs (or arms) of a stride seen
        # from the side: try the exchange itself.
        for left, right in ((LIMBS[0], LIMBS[1]), (LIMBS[2], LIMBS[3])):
            trial = swap_limbs(subject, state, left, right)
            if left[0].startswith("hip"):
                trial = feet_on_floor(
                    subject, flat_feet(subject, trial, obs, hypothesis.heading), obs
                )
            improved |= consider(trial)
        # The root moves last: before the limbs are found, the torso would lean toward
        # whatever they leave unexplained.
        for step in ROOT_STEPS:
            for d in axes:
                improved |= consider(_moved_root(state, offset=step * d))
        for degrees in ROOT_TURNS:
            for d in axes:
                turn = axis_angle_matrix(d, np.deg2rad(degrees))
                improved |= consider(_moved_root(state, turn=turn))
        if not improved:
            break
    return replace(hypothesis, state=state, score=best)


#: Pelvis drops of the root hypotheses, as fractions of the standing pelvis height.
DROPS = (0.0, 0.15, 0.3, 0.45)


def flipped(subject: Subject, obs: Observation, hypothesis: Hypothesis) -> Hypothesis:
    """The same limbs seen from the other side: torso turned 180 degrees about the up
    axis, each limb taking the world bone directions of its opposite.

    A ring of cameras sees the two almost alike (only feet, elbows, knees and the face
    tell front from back), so both are always fitted.
    """
    from perfcap.motion import axis_angle_matrix

    _, glob = forward_kinematics(
        subject.joints, hypothesis.state.local_rotations, hypothesis.state.root_translation
    )
    local = hypothesis.state.local_rotations.copy()
    local[0] = axis_angle_matrix(obs.up, np.pi) @ local[0]
    state = ArticulatedState(local, hypothesis.state.root_translation)
    for mine, other in ((0, 1), (1, 0), (2, 3), (3, 2)):
        for joint, child in zip(LIMBS[mine][:2], LIMBS[mine][1:], strict=True):
            o_joint, o_child = (
                LIMBS[other][LIMBS[mine].index(joint)],
                LIMBS[other][LIMBS[mine].index(child)],
            )
            d = glob[J[o_joint]] @ (subject.joints[J[o_child]] - subject.joints[J[o_joint]])
            state = set_direction(state, subject.joints, J[joint], J[child], d)
    heading = hypothesis.heading + np.pi
    state = feet_on_floor(subject, flat_feet(subject, state, obs, heading), obs)
    return Hypothesis(state, np.inf, heading, hypothesis.pitch)


#: Statures a searched pose is re-scored at, as fractions of the first guess.
STATURE_STEPS = (0.85, 0.9, 0.95, 1.0, 1.05)

#: A stature replaces the guess only when it lowers the search score by this fraction
#: (a smaller body hides a misplaced limb's errors a little: a tie favours it).
STATURE_MARGIN = 0.03


def pose_points(subject: Subject, state: ArticulatedState, index: np.ndarray) -> np.ndarray:
    """Posed positions of some of a subject's vertices, (n, 3) metres."""
    from perfcap.body import skin

    joints, glob = forward_kinematics(subject.joints, state.local_rotations, state.root_translation)
    return skin(subject.vertices[index], subject.weights[index], subject.joints, joints, glob)


#: Forward and backward shifts of each root hypothesis from the hull-centred position,
#: as fractions of the stature (a crouch or a bend puts the pelvis well behind the
#: body's centroid).
SHIFTS = (-0.1, 0.0, 0.1)

#: Core vertices scored per root hypothesis.
CORE_POINTS = 300


def root_hypotheses(
    subject: Subject, obs: Observation, views: list[SearchView], options: RegisterOptions
) -> list[Hypothesis]:
    """Every root hypothesis of a subject, scored by its core (torso and head).

    For each pitch the subject is posed once (heading 0, legs plumb, feet on the floor,
    centred over the hull); headings turn it about the vertical through its pelvis and
    re-centre it, drops (:data:`DROPS`) lower it and shifts (:data:`SHIFTS`) move it
    along its heading, all on a subsample of the core's vertices, scored in batches.
    """
    from perfcap.motion import axis_angle_matrix

    core = core_vertices(subject)
    core = core[:: max(1, len(core) // CORE_POINTS)]
    stature = float(np.ptp(subject.vertices[:, 2]))
    batch = BatchScore(views, scale=COARSE_SCALE)
    states, meta, clouds = [], [], []
    for pitch in np.deg2rad(options.pitches):
        base = root_hypothesis(subject, obs, 0.0, float(pitch), 0.0)
        vertices, joints = pose(subject, base)
        pelvis = joints[J["pelvis"]]
        centroid = surface_centroid(vertices, subject.faces)
        height = float((pelvis - obs.floor * obs.up) @ obs.up)
        forward0 = base.local_rotations[0] @ FORWARD
        forward0 -= (forward0 @ obs.up) * obs.up
        forward0 /= max(np.linalg.norm(forward0), 1e-9)
        for k in range(options.headings):
            heading = 2 * np.pi * k / options.headings
            turn = axis_angle_matrix(obs.up, heading)
            centre = obs.hull_centroid - (pelvis + turn @ (centroid - pelvis))
            centre -= (centre @ obs.up) * obs.up
            points = pelvis + (vertices[core] - pelvis) @ turn.T
            local = base.local_rotations.copy()
            local[0] = turn @ local[0]
            forward = turn @ forward0
            for drop in DROPS:
                for shift in SHIFTS:
                    move = centre - drop * height * obs.up + shift * stature * forward
                    clouds.append(points + move)
                    states.append(ArticulatedState(local, base.root_translation + move))
                    meta.append((heading, float(pitch)))
    scores = batch.scores(np.asarray(clouds))
    return [
        Hypothesis(state, float(score), heading, pitch)
        for state, score, (heading, pitch) in zip(states, scores, meta, strict=True)
    ]


#: Best root hypotheses refined before the distinct ones are kept.
ROOT_REFINE = 30

#: Root hypotheses closer than this in heading (degrees), at the same pitch, are one.
HEADING_SEPARATION = 45.0


def distinct(hypotheses: list[Hypothesis], count: int) -> list[Hypothesis]:
    """The best ``count`` hypotheses, skipping near-duplicates of a better one (same
    pitch and a heading within :data:`HEADING_SEPARATION`)."""
    kept: list[Hypothesis] = []
    for h in sorted(hypotheses, key=lambda h: h.score):
        near = any(
            abs(h.pitch - k.pitch) < 1e-9
            and abs((np.rad2deg(h.heading - k.heading) + 180.0) % 360.0 - 180.0)
            < HEADING_SEPARATION
            for k in kept
        )
        if not near:
            kept.append(h)
        if len(kept) == count:
            break
    return kept


def restature(
    subject: Subject,
    obs: Observation,
    views: list[SearchView],
    hypothesis: Hypothesis,
) -> tuple[Subject, Hypothesis]:
    """The searched pose re-scored at other statures (:data:`STATURE_STEPS` times the
    subject's); the best subject and pose, feet on the floor and root refined.

    Local rotations do not depend on the body's size, so a pose found with a guessed
    stature carries over; the hull's height misjudges the stature whenever the arms are
    raised or the legs bent.
    """
    batch = BatchScore(views)
    points = np.arange(0, len(subject.vertices), max(1, len(subject.vertices) // BODY_POINTS))
    reference = float(batch.scores(pose_points(subject, hypothesis.state, points)[None])[0])
    best_subject, best, best_score = subject, hypothesis, reference
    for factor in STATURE_STEPS:
        if factor == 1.0:
            continue
        stature = float(np.clip(factor * subject.shape.stature, *STATURE_RANGE))
        if abs(stature - subject.shape.stature) < 1e-6:
            continue
        other = shape_subject(subject.shape.replace(stature=stature))
        scale = stature / subject.shape.stature
        # The pelvis keeps its height above the floor in proportion.
        _, joints = pose(subject, hypothesis.state)
        pelvis = joints[J["pelvis"]]
        target = pelvis - (1.0 - scale) * ((pelvis @ obs.up) - obs.floor) * obs.up
        state = ArticulatedState(
            hypothesis.state.local_rotations, target - other.joints[J["pelvis"]]
        )
        state = feet_on_floor(other, state, obs)
        trial = refine_root(other, batch, replace(hypothesis, state=state), points, steps=3)
        if trial.score < best_score and trial.score < (1.0 - STATURE_MARGIN) * reference:
            best_subject, best, best_score = other, trial, trial.score
    return best_subject, best


#: Vertices of the whole body drawn by batch scores of whole poses.
BODY_POINTS = 1500


def search_pose(
    obs: Observation, options: RegisterOptions, subject: Subject
) -> list[tuple[Subject, Hypothesis]]:
    """Ranked poses explaining the silhouettes (module docstring, step 2).

    Root hypotheses (heading, pitch, pelvis drop, forward shift) of the subject are
    ranked by how well the torso and head alone match the silhouettes (limbs anywhere
    leave the same observed area uncovered whatever the root, so the core's own
    mismatch ranks the roots) and refined; the best distinct ``options.hypotheses`` get
    one round of the limb search, a stature chosen by :func:`restature`, and the
    remaining rounds.

    Parameters
    ----------
    obs : Observation
    options : RegisterOptions
    subject : Subject
        The body to pose (for the shape space: a first stature guess).

    Returns
    -------
    list of (Subject, Hypothesis)
        For the ``options.fits`` best poses, the pose and its front-back flip
        (:func:`flipped`, searched for one round).
    """
    views = search_views(obs, subject.mean_edge, options.search_px_per_edge)
    core = core_vertices(subject)
    core = core[:: max(1, len(core) // CORE_POINTS)]
    batch = BatchScore(views, scale=COARSE_SCALE)
    roots = sorted(root_hypotheses(subject, obs, views, options), key=lambda h: h.score)
    # The best roots are refined (position and orientation, the core alone) before the
    # final choice: centring on the hull's centroid misplaces a crouch or a bend.
    refined = [refine_root(subject, batch, h, core) for h in roots[:ROOT_REFINE]]
    searched = []
    for h in distinct(refined, options.hypotheses):
        body = subject
        radii = bone_radii(body)
        h = replace(h, score=search_score(views, *pose(body, h.state), radii))
        h = search_limbs(body, obs, views, h, 1)
        if body.shape is not None:
            body, h = restature(body, obs, views, h)
            h = replace(h, score=search_score(views, *pose(body, h.state), bone_radii(body)))
        if options.rounds > 1:
            h = search_limbs(body, obs, views, h, options.rounds - 1)
        searched.append((body, h))
    searched.sort(key=lambda sh: sh[1].score)
    out = []
    for body, h in searched[: options.fits]:
        # Each good pose and its front-back flip (settled by one round of the search).
        flip = flipped(body, obs, h)
        flip = replace(flip, score=search_score(views, *pose(body, flip.state), bone_radii(body)))
        out += [(body, h), (body, search_limbs(body, obs, views, flip, 1))]
    return out


# --------------------------------------------------------------------------- residuals


@dataclass
class Residuals:
    """Linearised residuals of one iteration, each ``sqrt(w) (s + m . dx_v)``.

    ``vertex`` indexes the posed mesh, ``offset`` is ``s`` (metres), ``direction`` the
    unit ``m`` and ``weight`` ``w`` (the term's lambda included).
    """

    vertex: np.ndarray
    offset: np.ndarray
    direction: np.ndarray
    weight: np.ndarray
    terms: dict = field(default_factory=dict)

    def energy(self) -> float:
        return float(np.sum(self.weight * self.offset**2))


def _stack(parts: list[tuple[str, tuple]]) -> Residuals:
    """Concatenate named ``(vertex, offset, direction, weight)`` blocks."""
    terms = {}
    blocks = []
    for name, (v, s, m, w) in parts:
        terms[name] = float(np.sum(w * s**2))
        blocks.append((v, s, m, w))
    v, s, m, w = (np.concatenate(x) for x in zip(*blocks, strict=True))
    return Residuals(v.astype(np.int64), s, m, w, terms)


def hull_pairs(
    obs: Observation, posed: np.ndarray, normals: np.ndarray, gate: float
) -> tuple[np.ndarray, np.ndarray]:
    """Each hull sample with its nearest posed vertex whose normal agrees (dot > 0.5)."""
    from perfcap.articulated import nearest_agreeing

    query, match, _ = nearest_agreeing(
        cKDTree(posed), normals, obs.hull_points, obs.hull_normals, gate, 0.5
    )
    return query, match


def silhouette_terms(
    obs: Observation,
    posed: np.ndarray,
    normals: np.ndarray,
    faces: np.ndarray,
    options,
    uncovered_weight: float = 0.5,
) -> list[tuple[str, tuple]]:
    """The two-sided silhouette residuals at the posed mesh.

    Each side is a mean over everything it examined (satisfied pairs count as zeros):
    the outside term over the rim (vertex, view) pairs, the uncovered term over the
    observed contour pixels. Both energies are then mean squared contour distances in
    m^2, comparable between datasets with different camera counts and resolutions.
    """
    v, s, m, w, rim_weight = outside_residuals(obs.fields, posed, normals, options.silhouette_px)
    gate = float(options.gate * np.median(obs.sizes))
    v2, s2, m2, w2 = uncovered_residuals(
        obs.cameras, obs.contours, posed, normals, faces, options.silhouette_px, gate
    )
    n_contour = sum(len(c) for c in obs.contours)
    return [
        ("outside", (v, s, m, w / max(rim_weight, 1e-12))),
        ("uncovered", (v2, s2, m2, uncovered_weight * w2 / max(n_contour, 1))),
    ]


def hull_term(
    obs: Observation, posed: np.ndarray, normals: np.ndarray, weight: float, gate: float
) -> tuple:
    """Point-to-plane hull residuals ``n_y . (x_v - y)`` in the offset-direction form."""
    query, match = hull_pairs(obs, posed, normals, gate)
    n = obs.hull_normals[query]
    s = np.einsum("ij,ij->i", posed[match] - obs.hull_points[query], n)
    w = np.full(len(query), weight / max(len(obs.hull_points), 1))  # a mean over the samples
    return match, s, n, w


def residual_rows(
    subject: Subject,
    state: ArticulatedState,
    joints: np.ndarray,
    res: Residuals,
) -> np.ndarray:
    """Jacobian rows of the residuals w.r.t. the 48 pose unknowns, ``(m, 48)``.

    Row ``i`` is ``m_i^T d x_{v_i} / d delta`` (see :mod:`perfcap.articulated`).
    """
    from perfcap.articulated import _residual_jacobian

    return _residual_jacobian(
        subject.vertices,
        subject.weights,
        subject.joints,
        state,
        joints,
        res.vertex,
        res.direction,
        True,
    )


# --------------------------------------------------------------------------- priors


def _twist_axes(rest_joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Limb joints and their unit bone axes (rest pose), for :func:`twist_angles`."""
    joints, axes = [], []
    for upper, middle, end in LIMBS:
        for joint, child in ((upper, middle), (middle, end)):
            axis = rest_joints[J[child]] - rest_joints[J[joint]]
            joints.append(J[joint])
            axes.append(axis / np.linalg.norm(axis))
    return np.asarray(joints), np.asarray(axes)


def twist_angles(state: ArticulatedState, rest_joints: np.ndarray) -> np.ndarray:
    """Twist of each limb joint's local rotation about its bone, radians, (8,)."""
    joints, axes = _twist_axes(rest_joints)
    return np.einsum("ja,ja->j", log_so3(state.local_rotations[joints]), axes)


def limit_violations(state: ArticulatedState, rest_joints: np.ndarray) -> np.ndarray:
    """How far each limb is beyond the generous limits of :func:`plausible_upper` and
    :func:`plausible_lower`, per limit (0 within), in the torso's frame.

    Silhouettes cannot tell a kick forward from a leg thrown backwards by a body facing
    the other way; these limits can.
    """
    joints, glob = forward_kinematics(rest_joints, state.local_rotations, state.root_translation)
    torso = glob[J["pelvis"]]
    out = []
    for chain in LIMBS:
        a, b, c = (J[n] for n in chain)
        leg = chain[0].startswith("hip")
        side = 1.0 if chain[0].endswith("_l") else -1.0
        upper = torso.T @ (joints[b] - joints[a])
        lower = torso.T @ (joints[c] - joints[b])
        upper /= max(np.linalg.norm(upper), 1e-12)
        lower /= max(np.linalg.norm(lower), 1e-12)
        lateral = side * (upper @ LEFT)
        out.append(max(0.0, np.cos(np.deg2rad(150.0)) - upper @ lower))
        if leg:
            out += [
                max(0.0, upper @ UP - 0.6),
                max(0.0, -0.35 - lateral),
                max(0.0, -0.6 - upper @ FORWARD),
            ]
            # A knee bends backwards only (undefined for a thigh along the forward axis).
            fwd = FORWARD - (FORWARD @ upper) * upper
            norm = np.linalg.norm(fwd)
            out.append(max(0.0, lower @ fwd / norm - 0.25) if norm > 0.1 else 0.0)
        else:
            out += [max(0.0, -0.6 - lateral), max(0.0, -0.75 - upper @ FORWARD)]
    return np.asarray(out)


def prior_residuals(
    state: ArticulatedState,
    beta: np.ndarray,
    subject_joints: np.ndarray,
    options: RegisterOptions,
    fit_shape: bool,
) -> np.ndarray:
    """Stacked prior residuals: limb twists, joint limits and, when fitting shape, the
    shape prior."""
    parts = [
        np.sqrt(options.twist) * twist_angles(state, subject_joints),
        np.sqrt(options.limits) * limit_violations(state, subject_joints),
    ]
    if fit_shape:
        mean = np.array([_SHAPE_MEAN[n] for n in SHAPE_FIT])
        sigma = np.array([SHAPE_SIGMA[n] for n in SHAPE_FIT])
        parts.append(np.sqrt(options.shape_prior) * (beta - mean) / sigma)
    return np.concatenate(parts)


_SHAPE_MEAN = {
    "stature": 1.7,
    **{n: 1.0 for n in SEGMENTS},
    "gender": 0.5,
    "muscle": 0.5,
    "weight": 0.5,
}


def shape_vector(shape: Shape) -> np.ndarray:
    """The fitted parameters of a shape, in :data:`SHAPE_FIT` order."""
    return np.array([getattr(shape, n) for n in SHAPE_FIT], dtype=np.float64)


def vector_shape(beta: np.ndarray, base: Shape) -> Shape:
    """A shape with the fitted parameters ``beta``, clipped to their ranges."""

    values = {}
    for name, value in zip(SHAPE_FIT, beta, strict=True):
        low, high = PARAMETER_RANGES[name]
        values[name] = float(np.clip(value, low, high))
    return base.replace(**values)


# --------------------------------------------------------------------------- the fit


@dataclass(frozen=True)
class PoseShapeFit:
    """Result of :func:`fit_pose_shape`."""

    subject: Subject
    state: ArticulatedState
    vertices: np.ndarray
    joints: np.ndarray
    energy: float
    terms: dict
    iterations: int


def _evaluate(subject, state, obs, options, lam_hull, gate, fit_shape, beta):
    """Posed mesh and residuals at a state."""
    posed, joints = pose(subject, state)
    normals = vertex_normals(posed, subject.faces)
    parts = silhouette_terms(obs, posed, normals, subject.faces, options, options.uncovered_weight)
    if lam_hull > 0:
        parts.append(("hull", hull_term(obs, posed, normals, lam_hull, gate)))
    parts.append(("floor", floor_term(obs, posed)))
    res = _stack(parts)
    prior = prior_residuals(state, beta, subject.joints, options, fit_shape)
    return posed, joints, normals, res, prior


#: Weight of the floor term (per vertex below the floor, over the mesh's vertex count).
FLOOR_WEIGHT = 10.0


def floor_term(obs: Observation, posed: np.ndarray) -> tuple:
    """Vertices below the floor (the hull's lowest point) pushed up onto it.

    A sole seen from the side is no rim, so the silhouette terms barely hold the feet
    up; under a skirt nothing else does.
    """
    below = obs.floor - posed @ obs.up
    v = np.flatnonzero(below > 0)
    m = np.broadcast_to(-obs.up, (len(v), 3))
    w = np.full(len(v), FLOOR_WEIGHT / len(posed))
    return v, below[v], m, w


def fit_pose_shape(
    subject: Subject,
    state: ArticulatedState,
    obs: Observation,
    options: RegisterOptions,
    fit_shape: bool | None = None,
) -> PoseShapeFit:
    """Fit pose (and shape) to the silhouettes and hull (module docstring, step 3).

    Parameters
    ----------
    subject : Subject
        Starting body; with ``fit_shape`` its ``shape`` is the starting shape.
    state : ArticulatedState
        Starting pose (from :func:`search_pose`).
    obs : Observation
    options : RegisterOptions
    fit_shape : bool, optional
        Default ``options.shape and subject.shape is not None``.

    Returns
    -------
    PoseShapeFit
    """
    if fit_shape is None:
        fit_shape = options.shape and subject.shape is not None
    beta = shape_vector(subject.shape) if fit_shape else np.zeros(0)
    n_pose = N_UNKNOWNS
    n = n_pose + len(beta)
    e = subject.mean_edge
    gate = 10.0 * e
    mu = 1e-3
    energy_terms: dict = {}
    iterations = 0
    torso_only = np.concatenate(
        [np.arange(3), (3 + 3 * np.asarray(PART_JOINTS)[:, None] + np.arange(3)).ravel()]
    )
    for it in range(options.iterations):
        iterations = it + 1
        frac = it / max(options.iterations - 1, 1)
        lam_hull = options.lambda_hull * (1.0 - 0.9 * frac)
        posed, joints, normals, res, prior = _evaluate(
            subject, state, obs, options, lam_hull, gate, fit_shape, beta
        )
        energy = res.energy() + float(prior @ prior)
        energy_terms = dict(res.terms, prior=float(prior @ prior))
        if len(res.vertex) == 0:
            break
        sw = np.sqrt(res.weight)
        r = sw * res.offset
        Jp = residual_rows(subject, state, joints, res) * sw[:, None]
        blocks = [Jp]
        # Shape columns by forward differences of the posed vertices.
        shape_cols = []
        release_shape = fit_shape and it >= options.iterations // 4
        if fit_shape:
            for k, name in enumerate(SHAPE_FIT):
                h = SHAPE_STEP.get(name, 1e-2)
                b2 = beta.copy()
                b2[k] += h
                trial = shape_subject(vector_shape(b2, subject.shape))
                moved, _ = pose(trial, state)
                dx = (moved[res.vertex] - posed[res.vertex]) / h
                shape_cols.append(np.einsum("ij,ij->i", dx, res.direction) * sw)
            blocks.append(np.column_stack(shape_cols))
        Jr = np.hstack(blocks)
        # Prior Jacobian by forward differences (cheap: a few small rotations).
        prior_fn = _prior_function(subject, beta, options, fit_shape, state)
        Jpr = _numeric_jacobian(prior_fn, np.zeros(n), prior)
        H = Jr.T @ Jr + Jpr.T @ Jpr
        g = Jr.T @ r + Jpr.T @ prior
        free = np.arange(n)
        if it < options.iterations // 5:
            free = torso_only
        elif not release_shape:
            free = np.arange(n_pose)
        elif fit_shape and it < options.iterations // 2:
            free = np.concatenate([np.arange(n_pose), [n_pose]])  # stature first
        Hf, gf = H[np.ix_(free, free)], g[free]
        D = np.diag(Hf) + 1e-9 * max(float(np.mean(np.diag(Hf))), 1e-30)
        anchor = posed[res.vertex]
        accepted = False
        for _ in range(8):
            step = np.zeros(n)
            step[free] = np.linalg.solve(Hf + mu * np.diag(D), -gf)
            new_state = apply_update(state, step[:n_pose], subject.joints)
            new_subject, new_beta = subject, beta
            if fit_shape and np.any(step[n_pose:]):
                new_beta = beta + step[n_pose:]
                new_subject = shape_subject(vector_shape(new_beta, subject.shape))
                new_beta = shape_vector(new_subject.shape)
            moved, _ = pose(new_subject, new_state)
            rr = res.offset + np.einsum("ij,ij->i", moved[res.vertex] - anchor, res.direction)
            pr = prior_residuals(new_state, new_beta, new_subject.joints, options, fit_shape)
            e_new = float(np.sum(res.weight * rr**2) + pr @ pr)
            if np.isfinite(e_new) and e_new <= energy:
                accepted = True
                break
            mu *= 10.0
        if not accepted:
            if it >= options.iterations // 2:
                break
            continue
        mu = max(mu / 3.0, 1e-9)
        move = float(np.max(np.linalg.norm(moved - posed, axis=1)))
        state, subject, beta = new_state, new_subject, new_beta
        if move < 0.02 * e and it > options.iterations // 2:
            break
    posed, joints = pose(subject, state)
    return PoseShapeFit(subject, state, posed, joints, energy, energy_terms, iterations)


def _prior_function(subject, beta, options, fit_shape, state):
    """The prior residuals as a function of a step vector (for its Jacobian)."""
    n_pose = N_UNKNOWNS

    def f(step: np.ndarray) -> np.ndarray:
        s = apply_update(state, step[:n_pose], subject.joints)
        b = beta + step[n_pose:] if fit_shape else beta
        return prior_residuals(s, b, subject.joints, options, fit_shape)

    return f


def _numeric_jacobian(f, x0: np.ndarray, f0: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Forward-difference Jacobian of a vector function."""
    out = np.empty((len(f0), len(x0)))
    for k in range(len(x0)):
        x = x0.copy()
        x[k] += h
        out[:, k] = (f(x) - f0) / h
    return out


# --------------------------------------------------------------------------- refinement


def uniform_laplacian(n_vertices: int, faces: np.ndarray):
    """Graph Laplacian ``I - D^-1 A`` of a mesh's edges, sparse ``(V, V)``."""
    import scipy.sparse as sp

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    A = ((A + A.T) > 0).astype(np.float64).tocsr()
    degree = np.asarray(A.sum(axis=1)).ravel()
    return sp.identity(n_vertices, format="csr") - sp.diags(1.0 / degree) @ A


def refine_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    obs: Observation,
    options: RegisterOptions,
) -> np.ndarray:
    """Free-form refinement of a posed mesh toward the silhouettes (step 4).

    Minimises, over a displacement ``d`` of every vertex, the two-sided silhouette
    residuals ``sum w (s + m . d_v)^2`` (re-linearised each pass) plus
    ``smoothness * sum_v |(L d)_v|^2 / e^2`` scaled by the data's mean weight, with ``L``
    the mesh's graph Laplacian, plus a small pull of ``d`` to zero (the data says
    nothing about tangential sliding).

    Parameters
    ----------
    vertices : (V, 3) float, metres
        Posed mesh after the pose and shape fit.
    faces : (F, 3) int
    obs : Observation
    options : RegisterOptions

    Returns
    -------
    (V, 3) float64, metres
        Refined vertices (same topology).
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    n = len(vertices)
    L = uniform_laplacian(n, faces)
    LtL = (L.T @ L).tocsr()
    x = np.asarray(vertices, dtype=np.float64).copy()
    for _ in range(options.refine_iterations):
        normals = vertex_normals(x, faces)
        res = _stack(silhouette_terms(obs, x, normals, faces, options))
        if len(res.vertex) == 0:
            break
        # Data blocks: sum w m m^T per vertex (3x3) and sum w s m.
        wmm = res.weight[:, None, None] * res.direction[:, :, None] * res.direction[:, None, :]
        blocks = np.zeros((n, 3, 3))
        np.add.at(blocks, res.vertex, wmm)
        rhs = np.zeros((n, 3))
        np.add.at(rhs, res.vertex, -(res.weight * res.offset)[:, None] * res.direction)
        scale = float(np.sum(blocks[:, [0, 1, 2], [0, 1, 2]]) / n)
        lam = options.smoothness * scale
        rows = (3 * np.arange(n)[:, None, None] + np.arange(3)[None, :, None]).repeat(3, 2)
        cols = (3 * np.arange(n)[:, None, None] + np.arange(3)[None, None, :]).repeat(3, 1)
        data = sp.csr_matrix((blocks.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * n, 3 * n))
        smooth = sp.kron(LtL, sp.identity(3), format="csr") * lam
        anchor = sp.identity(3 * n, format="csr") * (1e-3 * lam)
        d = spsolve((data + smooth + anchor).tocsc(), rhs.ravel()).reshape(n, 3)
        x = x + d
    return x


# --------------------------------------------------------------------------- top level


@dataclass(frozen=True)
class Registration:
    """A registered subject.

    Attributes
    ----------
    frame : int
    vertices : (V, 3) float64, metres
        The reference mesh in the frame's pose (tracking topology).
    faces : (F, 3) int64
    joints : (15, 3) float64, metres
        The frame's skeleton.
    weights : (V, 15) float64
        Skinning weights.
    rest_vertices : (V, 3) float64, metres
        The same subject (refinement included) in the shape space's rest pose.
    rest_joints : (15, 3) float64, metres
    state : ArticulatedState
        Pose from the rest pose to the frame's.
    shape : Shape or None
        Fitted shape (None for a pose-only registration).
    overlap : dict of str to float
        Silhouette overlap error (percent) per view of the registered mesh.
    score : float
        Search score (mean overlap fraction at search resolution) of the chosen pose.
    candidates : list of dict
        Heading, pitch, search score and fitted overlap of every pose fitted.
    seconds : dict
        Wall time per step.
    """

    frame: int
    vertices: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    weights: np.ndarray
    rest_vertices: np.ndarray
    rest_joints: np.ndarray
    state: ArticulatedState
    shape: Shape | None
    overlap: dict
    score: float
    candidates: list
    seconds: dict

    @property
    def mean_overlap(self) -> float:
        """Mean overlap error over the views, percent."""
        return float(np.mean(list(self.overlap.values())))


def view_overlaps(cameras: list[Camera], masks: list[np.ndarray], vertices, faces) -> dict:
    """Silhouette overlap error (percent) of a mesh in each view, by camera name."""
    from perfcap.render import overlap_error, render_silhouette

    return {
        c.name: overlap_error(render_silhouette(c, vertices, faces), m)
        for c, m in zip(cameras, masks, strict=True)
    }


def unpose(
    subject: Subject, state: ArticulatedState, posed: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rest-pose vertices whose linear blend skinning by ``state`` gives ``posed``.

    Skinning is affine per vertex, ``x = A_v v + b_v``; this solves it per vertex.

    Returns
    -------
    vertices : (V, 3) float64, metres
    joints : (15, 3) float64, metres
        The subject's rest joints (unchanged).
    """
    joints, glob = forward_kinematics(subject.joints, state.local_rotations, state.root_translation)
    offsets = joints - np.einsum("jab,jb->ja", glob, subject.joints)
    A = np.einsum("vj,jab->vab", subject.weights, glob)
    b = subject.weights @ offsets
    rest = np.linalg.solve(A, (np.asarray(posed) - b)[:, :, None])[:, :, 0]
    return rest, subject.joints.copy()


#: The second-chance limb search must lower the search score by this fraction for its
#: pose to be fitted.
SECOND_CHANCE_GAIN = 0.002


def _mean_overlap(obs: Observation, fit: PoseShapeFit) -> float:
    """Mean silhouette overlap error (percent) of a fit over the observed views."""
    return float(
        np.mean(
            list(view_overlaps(obs.cameras, obs.masks, fit.vertices, fit.subject.faces).values())
        )
    )


def _candidate(subject: Subject, h: Hypothesis, fit: PoseShapeFit, mean: float, stage: str) -> dict:
    """What register.json records of one fitted pose."""
    return {
        "stage": stage,
        "stature_m": float(subject.shape.stature) if subject.shape else None,
        "heading_deg": float(np.rad2deg(h.heading)),
        "pitch_deg": float(np.rad2deg(h.pitch)),
        "search_score": float(h.score),
        "fit_overlap_pct": mean,
        "limit_violation": float(np.sum(limit_violations(fit.state, fit.subject.joints))),
        "iterations": fit.iterations,
    }


#: Iterations of the short fit every searched pose gets.
QUICK_ITERATIONS = 6

#: Searched poses given the full fit after the short one.
FULL_FITS = 2

#: Percentage points of overlap error that one unit of joint-limit violation costs when
#: fitted poses are compared.
LIMIT_SELECTION = 20.0


def selection_score(fit: PoseShapeFit, overlap: float) -> float:
    """How fitted poses are compared: mean overlap error (percent) plus joint-limit
    violations (:data:`LIMIT_SELECTION` points per unit)."""
    return overlap + LIMIT_SELECTION * float(
        np.sum(limit_violations(fit.state, fit.subject.joints))
    )


def register_frame(
    cameras: list[Camera],
    masks: list[np.ndarray | None],
    hull_vertices: np.ndarray,
    hull_faces: np.ndarray,
    hull_normals: np.ndarray,
    up: str,
    voxel_size: float,
    frame: int,
    options: RegisterOptions | None = None,
) -> Registration:
    """Register the built-in body to one frame (module docstring).

    Parameters
    ----------
    cameras : list of Camera
    masks : list of (H, W) bool or None
    hull_vertices, hull_faces, hull_normals : arrays
        The frame's visual hull.
    up : str
        The dataset's up axis.
    voxel_size : float, metres
    frame : int
    options : RegisterOptions, optional

    Returns
    -------
    Registration

    Raises
    ------
    InputError
        See :func:`observe`; also when the best fit's mean overlap error exceeds
        ``options.max_overlap``.
    """
    options = options or RegisterOptions()
    seconds: dict = {}
    t0 = time.perf_counter()
    obs = observe(
        cameras,
        masks,
        hull_vertices,
        hull_faces,
        hull_normals,
        up,
        voxel_size,
        frame,
        options.seed,
    )
    subject = shape_subject(Shape(stature=float(np.clip(obs.height, *STATURE_GUESS))))
    seconds["observe"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    hypotheses = search_pose(obs, options, subject)
    seconds["search"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    # Successive halving: a short fit of every searched pose, then the full fit of the
    # best two (a wrong front-back choice or a misplaced limb shows in a few iterations).
    quick = replace(options, iterations=QUICK_ITERATIONS)
    scored, candidates = [], []
    for subject, h in hypotheses:
        fit = fit_pose_shape(subject, h.state, obs, quick)
        mean = _mean_overlap(obs, fit)
        candidates.append(_candidate(subject, h, fit, mean, "quick"))
        scored.append((selection_score(fit, mean), fit, h))
    scored.sort(key=lambda x: x[0])
    best, best_score, best_h, best_overlap = None, np.inf, None, np.inf
    for _, quick_fit, h in scored[:FULL_FITS]:
        fit = fit_pose_shape(quick_fit.subject, quick_fit.state, obs, options)
        mean = _mean_overlap(obs, fit)
        candidates.append(_candidate(fit.subject, h, fit, mean, "full"))
        if selection_score(fit, mean) < best_score:
            best, best_score, best_h, best_overlap = fit, selection_score(fit, mean), h, mean
    # Second chance: with the fitted body and torso in place, one more limb search finds
    # a limb the first search put wrong (the fit cannot move a limb across the body).
    views = search_views(obs, best.subject.mean_edge, options.search_px_per_edge)
    radii = bone_radii(best.subject)
    start = replace(best_h, state=best.state)
    start = replace(start, score=search_score(views, *pose(best.subject, best.state), radii))
    again = search_limbs(best.subject, obs, views, start, 1)
    if again.score < (1.0 - SECOND_CHANCE_GAIN) * start.score:
        fit = fit_pose_shape(best.subject, again.state, obs, options)
        mean = _mean_overlap(obs, fit)
        candidates.append(_candidate(best.subject, again, fit, mean, "second chance"))
        if selection_score(fit, mean) < best_score:
            best, best_score, best_h, best_overlap = fit, selection_score(fit, mean), again, mean
    if best_overlap > options.max_overlap:
        raise InputError(
            f"register: frame {frame}: no plausible fit (mean silhouette overlap error "
            f"{best_overlap:.1f}% in the best pose, at most {options.max_overlap:g}% accepted)"
        )
    seconds["fit"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    vertices = best.vertices
    if options.refine_iterations > 0:
        vertices = refine_surface(vertices, best.subject.faces, obs, options)
    seconds["refine"] = time.perf_counter() - t0
    overlap = view_overlaps(obs.cameras, obs.masks, vertices, best.subject.faces)
    rest, rest_joints = unpose(best.subject, best.state, vertices)
    return Registration(
        frame=frame,
        vertices=vertices,
        faces=best.subject.faces,
        joints=best.joints,
        weights=best.subject.weights,
        rest_vertices=rest,
        rest_joints=rest_joints,
        state=best.state,
        shape=best.subject.shape,
        overlap=overlap,
        score=best_h.score,
        candidates=candidates,
        seconds=seconds,
    )


# --------------------------------------------------------------------------- pose only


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


def register_pose(
    subject: Subject,
    obs: Observation,
    options: RegisterOptions,
    guesses: list[ArticulatedState] = (),
    good_enough: float | None = None,
) -> tuple[PoseShapeFit, float]:
    """Fit the pose of a known subject to one frame (the shape stays).

    The guesses (e.g. the last good pose moved onto the new hull) are fitted first; when
    none reaches ``good_enough`` mean overlap error (percent), the full pose search runs
    too. No free-form refinement: the subject's surface is known.

    Returns
    -------
    fit : PoseShapeFit
        The best fit.
    overlap : float
        Its mean silhouette overlap error, percent.
    """
    best, best_overlap = None, np.inf
    for state in guesses:
        fit = fit_pose_shape(subject, state, obs, options, fit_shape=False)
        mean = _mean_overlap(obs, fit)
        if mean < best_overlap:
            best, best_overlap = fit, mean
    if good_enough is None or best_overlap > good_enough:
        for body, h in search_pose(obs, options, subject):
            fit = fit_pose_shape(body, h.state, obs, options, fit_shape=False)
            mean = _mean_overlap(obs, fit)
            if mean < best_overlap:
                best, best_overlap = fit, mean
    return best, best_overlap


def moved_onto(subject: Subject, joints: np.ndarray, obs: Observation) -> ArticulatedState:
    """A pose with the bones of ``joints`` (no twist), moved horizontally so that its
    surface centroid is over the hull's (the starting guess of a lost frame)."""
    state = state_from_joints(subject.joints, joints)
    return centre_on_hull(subject, state, obs)


def repose(
    reg: Registration,
    cameras: list[Camera],
    masks: list[np.ndarray | None],
    hull_vertices: np.ndarray,
    hull_faces: np.ndarray,
    hull_normals: np.ndarray,
    up: str,
    voxel_size: float,
    frame: int,
    options: RegisterOptions | None = None,
) -> Registration:
    """A registration carried to another frame: the same subject, the pose fitted there.

    Used when the shape is registered on a frame other than the first (the model must
    be in the first frame's pose) and when tracking is lost.

    Parameters
    ----------
    reg : Registration
        The registered subject.
    cameras, masks, hull_vertices, hull_faces, hull_normals, up, voxel_size, frame :
        The other frame, as for :func:`register_frame`.
    options : RegisterOptions, optional

    Returns
    -------
    Registration
        For ``frame``, the subject's shape and surface unchanged.
    """
    options = options or RegisterOptions()
    t0 = time.perf_counter()
    obs = observe(
        cameras,
        masks,
        hull_vertices,
        hull_faces,
        hull_normals,
        up,
        voxel_size,
        frame,
        options.seed,
    )
    subject = Subject(reg.rest_vertices, reg.faces, reg.weights, reg.rest_joints, None)
    guess = moved_onto(subject, reg.joints, obs)
    fit, overlap = register_pose(subject, obs, options, [guess], good_enough=None)
    views = view_overlaps(obs.cameras, obs.masks, fit.vertices, reg.faces)
    if overlap > options.max_overlap:
        raise InputError(
            f"register: frame {frame}: no plausible pose of the registered subject (mean "
            f"silhouette overlap error {overlap:.1f}%, at most {options.max_overlap:g}%)"
        )
    return replace(
        reg,
        frame=frame,
        vertices=fit.vertices,
        joints=fit.joints,
        state=fit.state,
        overlap=views,
        seconds={**reg.seconds, "repose": time.perf_counter() - t0},
    )
