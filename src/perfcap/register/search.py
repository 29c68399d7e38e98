"""Step 2 of the registration: the pose search against the silhouettes (see the
package docstring): root hypotheses, batched silhouette scores, the limb search,
interpenetration of bones, front-back flips."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from perfcap.articulated import (
    ArticulatedState,
    pose_articulated,
    rest_articulated_state,
)
from perfcap.body import forward_kinematics
from perfcap.cameras import Camera
from perfcap.motion import rotation_between
from perfcap.register.subject import (
    FORWARD,
    LEFT,
    LIMBS,
    STATURE_RANGE,
    UP,
    J,
    Observation,
    Subject,
    aim_limb,
    body_axes,
    centre_on_hull,
    feet_on_floor,
    heading_rotation,
    limb_bones,
    pose,
    pose_points,
    set_direction,
    shape_subject,
    surface_centroid,
    thigh_front,
)
from perfcap.skeleton import CHILDREN, N_JOINTS, PARENTS, PART_JOINTS

if TYPE_CHECKING:
    from perfcap.register import RegisterOptions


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


#: Bones of the arms (upper arms and forearms), in :data:`BONES` order.
ARM_BONES = np.flatnonzero(
    np.isin(BONES[:, 0], [J[n] for n in ("shoulder_l", "elbow_l", "shoulder_r", "elbow_r")])
)


def bone_radii(subject: Subject) -> np.ndarray:
    """Median distance of each part's vertices to its bone, (10,) metres.

    An arm counts only the vertices alongside its bone (their foot on the bone's line
    between its two joints): the hand continues the forearm's line, and counted as
    distances to the wrist it made a forearm 2.6 times too thick, so truly crossed
    forearms scored as passing through each other (crossed arms on 8 clean views
    registered 27-78 mm off). The legs keep their feet: a foot does stick out of the
    shin, and the thicker shins keep two legs a skirt hides from passing through each
    other (a walk in a skirt, feet left out: 105 mm off instead of 23).
    """
    from perfcap.skeleton import parts_from_weights

    labels = parts_from_weights(subject.weights)
    radii = np.zeros(len(BONES))
    for k, (a, b) in enumerate(BONES):
        v = subject.vertices[labels == a]
        p, q = subject.joints[a], subject.joints[b]
        t = (v - p) @ (q - p) / max(float((q - p) @ (q - p)), 1e-12)
        d = np.linalg.norm(v - p - np.clip(t, 0.0, 1.0)[:, None] * (q - p), axis=1)
        if k in ARM_BONES:
            d = d[(t > 0.0) & (t < 1.0)]
        if len(d):
            radii[k] = float(np.median(d))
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
    joints, _ = forward_kinematics(subject.joints, state.local_rotations, state.root_translation)
    bones = {chain: limb_bones(joints, chain) for chain in (left, right)}
    for mine, other in ((left, right), (right, left)):
        state = aim_limb(state, subject.joints, mine, *bones[other])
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
        front = thigh_front(upper)
        side = LEFT - (LEFT @ upper) * upper
        if front is not None:
            ok &= d @ front <= 0.25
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
        self.tables = []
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
            mask = grown[y0:y1, x0:x1]
            self.masks.append(mask)
            self.areas.append(max(int(grown.sum()), 1))
            drawn = np.zeros_like(mask)
            if base is not None:
                u, v = self._pixels(len(self.crops) - 1, base[None])
                drawn = self._draw(u, v, (0, 0, x1 - x0, y1 - y0))[0]
            self.bases.append(drawn)
            # Summed-area table of the base's disagreement with the silhouette: what the
            # pixels outside a batch's box contribute to every candidate's count.
            table = np.zeros((y1 - y0 + 1, x1 - x0 + 1), np.int64)
            table[1:, 1:] = np.cumsum(np.cumsum(drawn ^ mask, axis=0), axis=1)
            self.tables.append(table)

    def _pixels(self, k: int, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Integer pixels ``(C, n)`` u and v, in view ``k``'s crop, of ``(C, n, 3)`` points;
        a point behind the camera is put off the crop."""
        cx, cy, _, _ = self.crops[k]
        C, n, _ = points.shape
        pixels, depth = self.views[k].project(points.reshape(-1, 3))
        behind = ~(depth > 0)
        # Points behind the camera are put far off the crop, where nothing is drawn.
        pixels[behind] = -2.0 - max(cx, cy)
        u = np.floor(pixels[:, 0]).astype(np.intp) - cx
        v = np.floor(pixels[:, 1]).astype(np.intp) - cy
        return u.reshape(C, n), v.reshape(C, n)

    @staticmethod
    def _draw(u: np.ndarray, v: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
        """Stamp-drawn ``(C, h, w)`` bool of ``(C, n)`` integer pixels (crop coordinates)
        over the box ``(x, y, w, h)``; stamps outside the box are dropped."""
        x0, y0, w, h = box
        C, n = u.shape
        u, v = u.ravel() - x0, v.ravel() - y0
        # One pixel per point in a frame one pixel larger, then the 2x2 stamp as two
        # shifted ORs (cheaper than four writes per point).
        W, H = w + 1, h + 1
        ok = (u >= -1) & (v >= -1) & (u < w) & (v < h)
        flat = np.zeros(C * H * W, bool)
        cand = np.repeat(np.arange(C), n)[ok]
        flat[cand * (H * W) + (v[ok] + 1) * W + (u[ok] + 1)] = True
        grid = flat.reshape(C, H, W)
        grid[:, 1:, :] |= grid[:, :-1, :]
        grid[:, :, 1:] |= grid[:, :, :-1]
        return grid[:, 1:, 1:]

    def scores(self, points: np.ndarray, chunk: int = 256) -> np.ndarray:
        """Mean overlap error (fraction) of each candidate's points, ``(C, n, 3) -> (C,)``.

        Points drawn outside a crop are not counted (the crops reach far enough that
        no plausible candidate leaves them). Candidates are drawn only over the box their
        points span (a limb's reach is a small part of the crop); the pixels outside it
        count what the base alone does there.
        """
        C = len(points)
        total = np.zeros(C)
        for k in range(len(self.views)):
            u, v = self._pixels(k, points)
            _, _, w, h = self.crops[k]
            # The box the stamps can touch: a point stamps its pixel and the next ones.
            x0, y0 = max(int(u.min(initial=w)), 0), max(int(v.min(initial=h)), 0)
            x1 = max(min(int(u.max(initial=-2)) + 2, w), x0)
            y1 = max(min(int(v.max(initial=-2)) + 2, h), y0)
            box = (x0, y0, x1 - x0, y1 - y0)
            table = self.tables[k]
            inside = table[y1, x1] - table[y0, x1] - table[y1, x0] + table[y0, x0]
            outside = int(table[-1, -1] - inside)
            base = self.bases[k][y0:y1, x0:x1]
            mask = self.masks[k][y0:y1, x0:x1]
            for start in range(0, C, chunk):
                end = start + chunk
                drawn = self._draw(u[start:end], v[start:end], box) | base
                mismatch = np.count_nonzero(drawn ^ mask, axis=(1, 2)) + outside
                total[start:end] += mismatch / self.areas[k]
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
    foot: np.ndarray | None,
) -> ArticulatedState:
    """The pose with one limb set to its best-scoring plausible configuration.

    Two passes over :data:`FINE_DIRECTIONS` (body frame of the torso): the upper bone in
    every plausible direction, with the limb's bend kept and with the limb straight,
    then, for the best :data:`UPPER_KEEP` of those, the lower bone in every plausible
    direction. With ``foot`` (the feet's flat frame), a leg's foot is kept flat and the
    pose put back on the floor; with None (a tracked frame: a kicking foot is off the
    floor) the foot keeps its rotation relative to the shin.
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
    # The candidates are scored with the smallest rotations (a limb's roll barely shows
    # at search resolution); the chosen one is posed on its hinge.
    trial = aim_limb(state, subject.joints, chain, uppers[k], lowers[k])
    if leg and foot is not None:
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

    joints, _ = forward_kinematics(
        subject.joints, hypothesis.state.local_rotations, hypothesis.state.root_translation
    )
    local = hypothesis.state.local_rotations.copy()
    local[0] = axis_angle_matrix(obs.up, np.pi) @ local[0]
    state = ArticulatedState(local, hypothesis.state.root_translation)
    for mine, other in ((0, 1), (1, 0), (2, 3), (3, 2)):
        state = aim_limb(state, subject.joints, LIMBS[mine], *limb_bones(joints, LIMBS[other]))
    heading = hypothesis.heading + np.pi
    state = feet_on_floor(subject, flat_feet(subject, state, obs, heading), obs)
    return Hypothesis(state, np.inf, heading, hypothesis.pitch)


#: Statures a searched pose is re-scored at, as fractions of the first guess.
STATURE_STEPS = (0.85, 0.9, 0.95, 1.0, 1.05)


#: A stature replaces the guess only when it lowers the search score by this fraction
#: (a smaller body hides a misplaced limb's errors a little: a tie favours it).
STATURE_MARGIN = 0.03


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
