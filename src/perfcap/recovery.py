"""Loss-of-track recovery: a frame the tracker lost is registered again from its own hull.

The tracker follows the surface from frame to frame; when a frame goes wrong (a fit that
diverged, a frame whose hull lies beyond the partition's reach so that no target is
left, a subject that jumped out from under the fit) every later frame inherits the
error. :func:`is_lost` tells such a frame from the silhouettes; :func:`recover_frame`
fits the known subject's pose to the frame's hull and silhouettes with the
registration's machinery (:func:`perfcap.register.register_pose`, shape kept: the
reference model's own surface and skinning), starting from the last good pose moved
onto the new hull and falling back to the full pose search, and returns the fit in the
tracker's terms (patch transforms by Kabsch, joints). The frame's status becomes
``reregistered``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

logger = logging.getLogger("perfcap")

#: Statuses of frames whose fit a recovery corrected: the motion into such a frame is a
#: correction of the last one's error, not a velocity, so the next frame starts from the
#: fit itself (no constant-velocity prediction).
CORRECTED = ("reregistered", "limb-recovered")

#: A fit with more than this fraction of its vertices outside some silhouette (by more
#: than :data:`LOST_EDGES` model edges) has lost the subject.
LOST_FRACTION = 0.2

#: A frame whose partition rejected more than this share of the hull (farther from the
#: last fit than the frame's motion allows) has lost the subject, whatever its fit does:
#: with soft joints a fit can stretch its limbs toward a jumped subject and stay mostly
#: inside the silhouettes. Measured: 0.89 at a 40 cm jump; 0.49 at most on the first
#: frames of 4 noisy views (phantom volume) and 0.13-0.41 on the others.
LOST_REJECTED = 0.75

#: Tolerance of :func:`outside_fraction`, in mean model edges (silhouette noise and holes
#: stay well within it).
LOST_EDGES = 2.0

#: A guessed pose whose fit reaches this mean overlap error (percent) is kept without
#: running the full pose search.
GOOD_ENOUGH = 10.0


def outside_fraction(fields: Sequence, vertices: np.ndarray, tolerance: float) -> float:
    """Fraction of vertices that project outside at least one silhouette by more than
    ``tolerance`` metres (measured in each view's pixels at the vertex's depth).

    Parameters
    ----------
    fields : sequence of perfcap.silhouette.DistanceField
    vertices : (V, 3) float, metres
    tolerance : float, metres

    Returns
    -------
    float
        In [0, 1]; 0 without fields.
    """
    from perfcap.silhouette import sample

    if not fields or len(vertices) == 0:
        return 0.0
    outside = np.zeros(len(vertices), bool)
    for field in fields:
        cam = field.camera
        pixels, depth = cam.project(vertices)
        size = np.array([cam.width, cam.height])
        seen = (depth > 0) & np.all((pixels >= 0) & (pixels <= size - 1), axis=1)
        distance, _ = sample(field, pixels[seen])
        focal = float(np.sqrt(abs(np.linalg.det(cam.K[:2, :2]))))
        outside[np.flatnonzero(seen)] |= distance > focal * tolerance / depth[seen]
    return float(outside.mean())


def is_lost(
    status: str,
    hull_empty: bool,
    fields: Sequence,
    vertices,
    mean_edge: float,
    rejected: float = 0.0,
) -> bool:
    """Whether a tracked frame has lost the subject.

    Lost: a fit that ``diverged``; ``no-targets`` while the hull is not empty (the
    subject is there, the partition found nothing of it near the last fit); more than
    :data:`LOST_REJECTED` of the hull ``rejected`` by the partition's distance criterion
    (:func:`perfcap.partition.rejected_share`); or more than :data:`LOST_FRACTION` of the
    fit outside the silhouettes.
    """
    if status == "diverged":
        return True
    if status == "no-targets":
        return not hull_empty
    if rejected > LOST_REJECTED:
        return True
    return outside_fraction(fields, vertices, LOST_EDGES * mean_edge) > LOST_FRACTION


@dataclass(frozen=True)
class Recovery:
    """A re-registered frame, in the tracker's terms.

    Attributes
    ----------
    vertices : (V, 3) float64, metres
        The posed reference mesh.
    joints : (15, 3) float64, metres
    patch_R : (Np, 3, 3) float64
    patch_t : (Np, 3) float64, metres
        Patch transforms taking the reference to ``vertices`` (Kabsch per patch).
    overlap : float, percent
        Mean silhouette overlap error of the fit.
    seconds : float
    """

    vertices: np.ndarray
    joints: np.ndarray
    patch_R: np.ndarray
    patch_t: np.ndarray
    overlap: float
    seconds: float


def skinning_weights(model) -> np.ndarray:
    """The model's skinning weights, or rigid weights from its part labels."""
    from perfcap.skeleton import N_JOINTS

    if model.skin_weights is not None:
        return np.asarray(model.skin_weights, dtype=np.float64)
    weights = np.zeros((model.n_vertices, N_JOINTS))
    weights[np.arange(model.n_vertices), model.labels] = 1.0
    return weights


def observe_frame(hull, cameras: Sequence, masks: Sequence, up: str, frame: int, options):
    """:func:`perfcap.register.observe` of a frame's hull and views.

    Raises
    ------
    InputError
        The frame cannot be registered.
    """
    from perfcap.register import observe

    return observe(
        list(cameras),
        list(masks),
        hull.vertices,
        hull.faces,
        hull.normals,
        up,
        hull.voxel_size,
        frame,
        options.seed,
    )


def recover_frame(
    model,
    hull,
    cameras: Sequence,
    masks: Sequence,
    up: str,
    frame: int,
    last_joints: np.ndarray,
    options=None,
) -> Recovery:
    """Register the known subject again on one frame (module docstring).

    Parameters
    ----------
    model : perfcap.model.TrackingModel
    hull : perfcap.hull.HullResult
        The frame's hull.
    cameras, masks : sequences
        The frame's views and silhouettes (None for a missing view).
    up : str
        The dataset's up axis.
    frame : int
    last_joints : (15, 3) float, metres
        Joints of the last good fit (the starting guess).
    options : perfcap.register.RegisterOptions, optional

    Returns
    -------
    Recovery

    Raises
    ------
    InputError
        The frame cannot be registered (see :func:`perfcap.register.observe`).
    """
    import time

    from perfcap.fit import patch_transforms
    from perfcap.register import (
        RegisterOptions,
        canonical_subject,
        moved_onto,
        register_pose,
    )

    start = time.perf_counter()
    options = options or RegisterOptions()
    obs = observe_frame(hull, cameras, masks, up, frame, options)
    subject, _, _ = canonical_subject(
        model.vertices, model.faces, skinning_weights(model), model.joints
    )
    guess = moved_onto(subject, np.asarray(last_joints, dtype=np.float64), obs)
    fit, overlap = register_pose(subject, obs, options, [guess], good_enough=GOOD_ENOUGH)
    R, t = patch_transforms(model.vertices, fit.vertices, model.vertex_patch, model.patch_centres)
    return Recovery(fit.vertices, fit.joints, R, t, overlap, time.perf_counter() - start)


def recover_if_lost(
    model,
    result,
    hull,
    cameras: Sequence,
    masks: Sequence,
    up: str,
    fields: Sequence,
    frame: int,
    last_joints: np.ndarray,
    options=None,
    rejected: float = 0.0,
):
    """The tracker's result for a frame, or its recovery when the frame lost the subject.

    Parameters
    ----------
    model : perfcap.model.TrackingModel
    result : perfcap.track.FitResult
        The tracker's fit; replaced in place when recovered (status ``reregistered``).
    hull : perfcap.hull.HullResult
    cameras, masks : sequences
    up : str
    fields : sequence of DistanceField
        The frame's silhouette distance fields (for :func:`is_lost`).
    frame : int
    last_joints : (15, 3) float
        Joints of the previous fit.
    options : perfcap.register.RegisterOptions, optional
    rejected : float
        Share of the hull the partition rejected (:func:`is_lost`).

    Returns
    -------
    perfcap.track.FitResult
    """
    from perfcap.errors import InputError
    from perfcap.track import TrackState

    lost = is_lost(result.status, hull.empty, fields, result.vertices, model.mean_edge, rejected)
    if not lost:
        return result
    logger.info("track frame %d: lost (%s); registering it again", frame, result.status)
    try:
        rec = recover_frame(model, hull, cameras, masks, up, frame, last_joints, options)
    except InputError as exc:
        logger.warning("track frame %d: no recovery: %s", frame, exc)
        return result
    result.state = TrackState(rec.patch_R, rec.patch_t, rec.joints)
    result.vertices = rec.vertices
    result.status = "reregistered"
    result.seconds += rec.seconds
    logger.info("track frame %d: re-registered (overlap %.2f%%)", frame, rec.overlap)
    return result


# --- a lost limb -------------------------------------------------------------------------

#: Margin, in mean model edges, by which the fit's rendering is grown before foreground
#: it leaves uncovered counts as unexplained (silhouette noise and a slightly thin fit
#: stay within it).
LIMB_MARGIN = 2.0

#: Unexplained hull patches smaller than this share of the model's surface area are
#: left to the tracker. A hand is about 2 % of a body's surface, a forearm with its hand
#: 5 % (three bodies measured); a fist the fit left 6 cm behind leaves 0.36 % in one
#: patch (8 views, more split off). Measured on the 30 clips of the fast and smooth
#: suites, 0.25 % against 0.5 %: on the 17 clips of 4 noisy views, runs of frames off by
#: 10 cm shorter on 3 (boxA 4 -> 1, cmuC 4 -> 3) and longer on none, wrist and ankle
#: errors lower on 8 (boxing at 1.5x 11.6 -> 8.9 mm, CMU at 3x 15.0 -> 13.6) and higher
#: on 2 (boxA 17.1 -> 18.0, boxD 12.8 -> 12.9); on the 13 clips of 8 views, the same.
LIMB_AREA = 0.0025

#: A limb is searched for when an unexplained patch lies within this multiple of the
#: limb's length (its two bones) from its root joint.
LIMB_REACH = 1.25

#: Limbs searched per unexplained patch, the nearest first (:func:`limbs_in_reach`). All
#: four: a hook ends nearer the other shoulder, and with the two nearest only, boxing on 4
#: noisy views lost a wrist for 4 frames (wrist and ankle error 10.1 -> 16.7 mm).
LIMB_CANDIDATES = 4

#: Resolution of the limb search's images: one mean model edge spans this many pixels
#: (twice the registration's: a forearm must be told from its neighbourhood).
LIMB_PX_PER_EDGE = 2.0


def unexplained_patches(
    hull,
    cameras: Sequence,
    masks: Sequence,
    vertices: np.ndarray,
    faces: np.ndarray,
    margin: float,
    sign: int | None = None,
) -> tuple[list[np.ndarray], np.ndarray]:
    """Connected patches of hull surface that some view sees where the fit explains nothing.

    Parameters
    ----------
    hull : perfcap.hull.HullResult
    cameras, masks : sequences
        The frame's views and silhouettes (None for a missing view).
    vertices : (V, 3) float, metres
        The fitted surface.
    faces : (F, 3) int
    margin : float, metres
        Growth of the fit's rendering (:func:`perfcap.partition.unexplained_support`).
    sign : int, optional
        :func:`perfcap.hull.winding` of ``faces`` if known.

    Returns
    -------
    patches : list of (n_i,) int
        Hull vertex indices of each patch, largest area first.
    areas : (len(patches),) float, square metres
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from perfcap.partition import unexplained_support

    n = len(hull.vertices)
    if n == 0 or len(hull.faces) == 0:
        return [], np.zeros(0)
    supported = unexplained_support(hull.vertices, cameras, masks, vertices, faces, margin, sign)
    if not supported.any():
        return [], np.zeros(0)
    hf = np.asarray(hull.faces, dtype=np.int64)
    vertex_area = np.bincount(
        hf.ravel(), np.repeat(face_areas(hull.vertices, hf) / 3.0, 3), minlength=n
    )
    edges = np.concatenate([hf[:, [0, 1]], hf[:, [1, 2]], hf[:, [2, 0]]])
    edges = edges[supported[edges[:, 0]] & supported[edges[:, 1]]]
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    index = np.flatnonzero(supported)
    areas = np.bincount(label[index], vertex_area[index])
    order = [k for k in np.argsort(-areas, kind="stable") if areas[k] > 0]
    return [index[label[index] == k] for k in order], areas[order]


def limbs_in_reach(joints: np.ndarray, rest_joints: np.ndarray, points: np.ndarray) -> list:
    """The limb chains (:data:`perfcap.register.subject.LIMBS`) that may have lost ``points``.

    A chain qualifies when its root joint lies within :data:`LIMB_REACH` limb lengths (its
    two bones) of some of the points; of those, the :data:`LIMB_CANDIDATES` nearest in
    limb lengths are returned, nearest first.
    """
    from perfcap.register.subject import LIMBS, J

    found = []
    for chain in LIMBS:
        a, b, c = (J[n] for n in chain)
        length = np.linalg.norm(rest_joints[b] - rest_joints[a]) + np.linalg.norm(
            rest_joints[c] - rest_joints[b]
        )
        near = float(np.min(np.linalg.norm(points - joints[a], axis=1))) / length
        if near <= LIMB_REACH:
            found.append((near, chain))
    found.sort(key=lambda item: item[0])
    return [chain for _, chain in found[:LIMB_CANDIDATES]]


#: Swivels of the elbow (knee) about the root-to-target axis tried by
#: :func:`reach_directions`.
SWIVELS = 12


def reach_directions(
    root: np.ndarray, lengths: tuple[float, float], target: np.ndarray, ends: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Bone directions of a two-bone limb whose end joint lies on the way to ``target``.

    The end joint is put at each distance of ``ends`` from the root along the root ->
    target line (clipped to what the limb can reach), and the middle joint at
    :data:`SWIVELS` positions on the circle of two-bone solutions about that line.

    Parameters
    ----------
    root : (3,) float, metres
    lengths : (upper, lower) float, metres
    target : (3,) float, metres
    ends : (m,) float, metres
        Distances of the end joint from the root.

    Returns
    -------
    upper, lower : (m * SWIVELS, 3) float
        Unit directions of the two bones.
    """
    l1, l2 = lengths
    axis = target - root
    axis = axis / max(float(np.linalg.norm(axis)), 1e-12)
    e1, e2 = perpendiculars(axis)
    angles = 2 * np.pi * np.arange(SWIVELS) / SWIVELS
    ring = np.cos(angles)[:, None] * e1 + np.sin(angles)[:, None] * e2  # (S, 3)
    d = np.clip(np.asarray(ends, dtype=np.float64), abs(l1 - l2) + 1e-3, 0.999 * (l1 + l2))
    # Middle joint: distance a along the axis and h off it (law of cosines).
    a = (l1**2 - l2**2 + d**2) / (2 * d)
    h = np.sqrt(np.maximum(l1**2 - a**2, 0.0))
    middle = root + a[:, None, None] * axis + h[:, None, None] * ring[None]  # (m, S, 3)
    end = root + d[:, None, None] * axis
    upper = (middle - root) / l1
    lower = end - middle
    lower /= np.linalg.norm(lower, axis=-1, keepdims=True)
    return upper.reshape(-1, 3), lower.reshape(-1, 3)


def reach_trial(subject, state, views: list, chain: tuple[str, str, str], points: np.ndarray):
    """The pose with one limb reaching into unexplained hull points, best of
    :func:`reach_directions` against the silhouettes.

    The target is the point at the 95th percentile of distance from the limb's root (the
    far end of a punch or kick, a stray spike aside); the end joint is tried at the
    target and up to one hand (foot) length short of it, the hand's length being how far
    the vertices skinned mostly to the end joint reach from it.

    Parameters
    ----------
    subject : perfcap.register.subject.Subject
    state : perfcap.articulated.ArticulatedState
    views : list of perfcap.register.search.SearchView
    chain : (joint, middle, end) names
    points : (n, 3) float, metres

    Returns
    -------
    perfcap.articulated.ArticulatedState
    """
    from perfcap.body import forward_kinematics
    from perfcap.register.search import LimbSearch, limb_poses
    from perfcap.register.subject import set_direction
    from perfcap.skeleton import JOINT_NAMES

    a, b, c = (JOINT_NAMES.index(n) for n in chain)
    rest = subject.joints
    joints, _ = forward_kinematics(rest, state.local_rotations, state.root_translation)
    distance = np.linalg.norm(points - joints[a], axis=1)
    target = points[np.argsort(distance)[int(0.95 * (len(points) - 1))]]
    own = np.argmax(subject.weights, axis=1) == c
    hand = float(np.max(np.linalg.norm(subject.vertices[own] - rest[c], axis=1), initial=0.0))
    lengths = (float(np.linalg.norm(rest[b] - rest[a])), float(np.linalg.norm(rest[c] - rest[b])))
    ends = np.linalg.norm(target - joints[a]) - hand * np.array([0.0, 0.5, 1.0])
    upper, lower = reach_directions(joints[a], lengths, target, ends)
    glob, limb = limb_poses(subject, state, chain, upper, lower, None)
    k = int(np.argmin(LimbSearch(subject, state, views, chain).scores(glob, limb)))
    trial = set_direction(state, rest, a, b, upper[k])
    return set_direction(trial, rest, b, c, lower[k])


#: Step sizes (degrees) of :func:`polish_limb`'s pattern search, coarse to fine.
POLISH_STEPS = (16.0, 8.0, 4.0, 2.0)

#: Most moves :func:`polish_limb` takes at one step size.
POLISH_MOVES = 6


def perpendiculars(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to the unit ``d`` (3,) and to each other."""
    helper = np.eye(3)[int(np.argmin(np.abs(d)))]
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(d, e1)


def limb_moves(
    upper: np.ndarray, lower: np.ndarray, lengths: tuple[float, float], angle: float
) -> tuple[np.ndarray, np.ndarray]:
    """The ten small moves of a two-bone limb tried by :func:`polish_limb`.

    A swivel of both bones about the root -> end axis (the end joint stays), a turn of
    the whole limb about the two axes across the upper bone, and a turn of the lower bone
    about the two axes across it; each by +-``angle`` radians.

    Returns
    -------
    upper, lower : (10, 3) float
        Unit directions of the two bones.
    """
    from perfcap.motion import axis_angle_matrix

    end = lengths[0] * upper + lengths[1] * lower
    swivel = end / max(float(np.linalg.norm(end)), 1e-12)
    u1, u2 = perpendiculars(upper)
    l1, l2 = perpendiculars(lower)
    # A turn by -angle is the turn by +angle about the opposite axis.
    both = axis_angle_matrix(np.array([swivel, -swivel, u1, -u1, u2, -u2]), angle)
    lone = axis_angle_matrix(np.array([l1, -l1, l2, -l2]), angle)
    ups = np.vstack([both @ upper, np.tile(upper, (4, 1))])
    los = np.vstack([both @ lower, lone @ lower])
    return ups, los


def polish_limb(subject, state, chain: tuple[str, str, str], trial, search):
    """``trial``'s limb moved to the nearest local minimum of the search score.

    The limb search samples directions some 20 degrees apart; on few views a sampled
    configuration can sit a swivel away from the true one (the elbow out where the arm
    punches straight). A pattern search over :func:`limb_moves`, at each of
    :data:`POLISH_STEPS`, takes the best move while it lowers the score and keeps to the
    search's plausible directions (:func:`perfcap.register.search.plausible_upper` and
    ``plausible_lower``).

    Parameters
    ----------
    subject : perfcap.register.subject.Subject
    state : perfcap.articulated.ArticulatedState
        The pose the limb search started from (the rest of the body).
    chain : (joint, middle, end) names
    trial : perfcap.articulated.ArticulatedState
        ``state`` with the limb set by the search.
    search : perfcap.register.search.LimbSearch
        The chain's scores from ``state`` (made once per chain).

    Returns
    -------
    perfcap.articulated.ArticulatedState
    """
    from perfcap.body import forward_kinematics
    from perfcap.register.search import limb_poses, plausible_lower, plausible_upper
    from perfcap.register.subject import set_direction
    from perfcap.skeleton import JOINT_NAMES

    a, b, c = (JOINT_NAMES.index(n) for n in chain)
    rest = subject.joints
    leg = chain[0].startswith("hip")
    side = 1.0 if chain[0].endswith("_l") else -1.0
    torso = state.local_rotations[0]
    lengths = (float(np.linalg.norm(rest[b] - rest[a])), float(np.linalg.norm(rest[c] - rest[b])))
    joints, _ = forward_kinematics(rest, trial.local_rotations, trial.root_translation)
    upper = (joints[b] - joints[a]) / lengths[0]
    lower = (joints[c] - joints[b]) / lengths[1]
    start = limb_poses(subject, state, chain, upper[None], lower[None], None)
    best = float(search.scores(*start)[0])
    for step in POLISH_STEPS:
        for _ in range(POLISH_MOVES):
            ups, los = limb_moves(upper, lower, lengths, np.deg2rad(step))
            body_up, body_lo = ups @ torso, los @ torso
            # Ten candidates, each with its own upper bone: one test per candidate.
            pairs = zip(body_up, body_lo, strict=True)
            lower_ok = np.array([plausible_lower(u, d[None], leg)[0] for u, d in pairs])
            ok = plausible_upper(body_up, leg, side) & lower_ok
            if not ok.any():
                break
            scores = search.scores(*limb_poses(subject, state, chain, ups[ok], los[ok], None))
            k = int(np.argmin(scores))
            if not scores[k] < best - 1e-6:
                break
            best = float(scores[k])
            upper, lower = ups[ok][k], los[ok][k]
    moved = set_direction(state, rest, a, b, upper)
    return set_direction(moved, rest, b, c, lower)


def moved_limb(
    weights: np.ndarray,
    vertices: np.ndarray,
    joints: np.ndarray,
    before: tuple[np.ndarray, np.ndarray],
    after: tuple[np.ndarray, np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """A tracked surface and skeleton with the bones moved from one pose to another.

    Every bone's change of pose, ``x -> G'_j G_j^T (x - p_j) + p'_j``, is blended by the
    skinning weights and applied to the tracked surface (its shape, fitted by the
    tracker, is kept); a joint moves with its parent's bone.

    Parameters
    ----------
    weights : (V, 15) float
    vertices : (V, 3) float, metres
    joints : (15, 3) float, metres
        The tracked skeleton.
    before, after : ((15, 3), (15, 3, 3)) float
        Joint positions and global rotations of the two poses.

    Returns
    -------
    vertices : (V, 3) float, metres
    joints : (15, 3) float, metres
    """
    from perfcap.skeleton import PARENTS

    p0, G0 = before
    p1, G1 = after
    rel = G1 @ np.transpose(G0, (0, 2, 1))  # (15, 3, 3)
    moved = np.einsum("jab,vjb->vja", rel, vertices[:, None, :] - p0[None]) + p1[None]
    out = np.einsum("vj,vja->va", weights, moved) / np.maximum(weights.sum(axis=1), 1e-12)[:, None]
    parent = np.asarray(PARENTS[1:])
    new_joints = joints.copy()
    new_joints[1:] = np.einsum("jab,jb->ja", rel[parent], joints[1:] - p0[parent]) + p1[parent]
    return out, new_joints


def mean_overlap(cameras: Sequence, masks: Sequence, vertices: np.ndarray, faces: np.ndarray):
    """Mean silhouette overlap error (percent) of a surface over the views with a mask."""
    from perfcap.evaluate import overlap_errors

    errors = overlap_errors(cameras, vertices, faces, masks)
    return float(np.nanmean(errors)) if np.any(np.isfinite(errors)) else float("nan")


#: A limb re-fit replaces the tracker's fit only when it lowers the mean overlap error
#: by at least this much (percentage points).
LIMB_GAIN = 0.2


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Areas of a mesh's triangles, ``(F,)`` square metres."""
    from perfcap.render import face_planes

    return 0.5 * np.linalg.norm(face_planes(vertices, faces)[0], axis=1)


def recover_limbs(
    model,
    pm,
    result,
    targets,
    hull,
    cameras: Sequence,
    masks: Sequence,
    up: str,
    opts,
    frame: int,
    silhouettes: Sequence | None = None,
    options=None,
):
    """The tracker's result, or its re-fit with a lost limb found again.

    A limb that moved faster than the tracker could follow (a punch, a kick) leaves
    foreground unexplained in some view. When such a patch of the hull is large enough
    (:data:`LIMB_AREA`), every limb that can reach it (:func:`limbs_in_reach`) is set to its
    best-scoring configuration against the silhouettes by the registration's limb search
    (:func:`perfcap.register.search.best_limb`, foot free), the best limb, if it scores
    better than the fit's own pose, is moved there on the tracked surface
    (:func:`moved_limb`), and the frame is fitted again from that start with the patch's
    points as targets of any part. The re-fit is kept (status ``limb-recovered``) when it
    lowers the mean overlap error by :data:`LIMB_GAIN` points.

    Parameters
    ----------
    model : perfcap.model.TrackingModel
    pm : perfcap.track.PatchModel
    result : perfcap.track.FitResult
        The tracker's fit of the frame.
    targets : perfcap.track.Targets
        The targets it was fitted to.
    hull : perfcap.hull.HullResult
    cameras, masks : sequences
        The frame's views and silhouettes (None for a missing view).
    up : str
        The dataset's up axis.
    opts : perfcap.track.TrackOptions
    frame : int
    silhouettes : sequence of DistanceField, optional
        The silhouette term's fields, as the tracker had them.
    options : perfcap.register.RegisterOptions, optional

    Returns
    -------
    perfcap.track.FitResult
    """
    import time
    from dataclasses import replace

    from scipy.spatial import cKDTree

    from perfcap.body import forward_kinematics
    from perfcap.errors import InputError
    from perfcap.fit import patch_transforms
    from perfcap.register import RegisterOptions, canonical_subject
    from perfcap.register.search import (
        LimbSearch,
        best_limb,
        bone_radii,
        search_score,
        search_views,
    )
    from perfcap.register.subject import J, pose, state_from_joints
    from perfcap.track import Targets, TrackState, fit_frame

    if result.status not in ("ok", "retried"):
        return result
    start = time.perf_counter()
    e = model.mean_edge
    patches, areas = unexplained_patches(
        hull, cameras, masks, result.vertices, model.faces, LIMB_MARGIN * e, pm.winding
    )
    if not patches:
        return result
    needed = LIMB_AREA * float(face_areas(model.vertices, model.faces).sum())
    big = [p for p, a in zip(patches, areas, strict=True) if a >= needed]
    logger.debug(
        "track frame %d: unexplained hull patches %s m^2 (a limb needs %.4f)",
        frame,
        np.round(areas[:4], 4).tolist(),
        needed,
    )
    if not big:
        return result
    options = options or RegisterOptions()
    try:
        obs = observe_frame(hull, cameras, masks, up, frame, options)
    except InputError:
        return result
    weights = skinning_weights(model)
    subject, _, _ = canonical_subject(model.vertices, model.faces, weights, model.joints)
    joints = result.state.joints
    state = state_from_joints(subject.joints, joints)
    views = search_views(obs, e, LIMB_PX_PER_EDGE)
    radii = bone_radii(subject)
    best, best_score = None, search_score(views, *pose(subject, state), radii)
    reach: dict = {}  # chain -> the unexplained points it can reach
    for p in big:
        for chain in limbs_in_reach(joints, model.joints, hull.vertices[p]):
            reach[chain] = np.concatenate([reach.get(chain, np.zeros((0, 3))), hull.vertices[p]])
    for chain, points in reach.items():
        search = LimbSearch(subject, state, views, chain)
        for how, trial in (
            ("search", best_limb(subject, state, views, chain, obs, 0.0, None)),
            ("reach", reach_trial(subject, state, views, chain, points)),
        ):
            trial = polish_limb(subject, state, chain, trial, search)
            score = search_score(views, *pose(subject, trial), radii)
            logger.debug(
                "track frame %d: %s by %s, score %.4f (best %.4f)",
                frame,
                chain[0],
                how,
                score,
                best_score,
            )
            if score < best_score - 1e-6:
                best, best_score, moved_chain = trial, score, chain
    if best is None:
        return result
    before = forward_kinematics(subject.joints, state.local_rotations, state.root_translation)
    after = forward_kinematics(subject.joints, best.local_rotations, best.root_translation)
    vertices, new_joints = moved_limb(weights, result.vertices, joints, before, after)
    # The lost limb's own surface is the reference model's, posed: the tracker had bent
    # and twisted it away from its bones, and moving that surface with the bones carries
    # the damage along (boxing, 4 views: the arm 36 mm off the truth against 7 mm).
    share = weights[:, [J[n] for n in moved_chain]].sum(axis=1)[:, None]
    vertices = vertices + share * (pose(subject, best)[0] - vertices)
    R, t = patch_transforms(model.vertices, vertices, model.vertex_patch, model.patch_centres)
    # The unexplained points may belong to any part: the partition labelled them from a
    # fit that had lost the limb.
    cluster = np.concatenate(big)
    d, _ = cKDTree(hull.vertices[cluster]).query(targets.points, distance_upper_bound=1e-9)
    keep = ~np.isfinite(d)
    part = targets.part.copy()
    part[np.isin(part, [J[moved_chain[0]], J[moved_chain[1]]])] = -1
    refit_targets = Targets(
        np.concatenate([targets.points[keep], hull.vertices[cluster]]),
        np.concatenate([targets.normals[keep], hull.normals[cluster]]),
        np.concatenate([part[keep], np.full(len(cluster), -1)]),
        np.concatenate([targets.near_joint[keep], np.zeros(len(cluster), bool)]),
    )
    init = TrackState(R, t, new_joints)
    refit = fit_frame(pm, refit_targets, init, replace(opts, velocity=0.0), silhouettes)
    elapsed = time.perf_counter() - start
    result.seconds += elapsed
    if refit.status != "ok":
        return result
    old = mean_overlap(cameras, masks, result.vertices, model.faces)
    new = mean_overlap(cameras, masks, refit.vertices, model.faces)
    if not new < old - LIMB_GAIN:
        logger.info(
            "track frame %d: limb re-fit rejected (overlap %.2f%% -> %.2f%%)", frame, old, new
        )
        return result
    # No velocity from this frame (CORRECTED): the last one had lost the limb, so the
    # motion between the two is the correction, and extrapolated it flings the limb on.
    refit.state.prior = None
    refit.status = "limb-recovered"
    refit.iterations += result.iterations
    refit.seconds = result.seconds
    refit.timings = result.timings
    logger.info("track frame %d: limb found again (overlap %.2f%% -> %.2f%%)", frame, old, new)
    return refit
