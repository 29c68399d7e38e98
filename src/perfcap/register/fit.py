"""Step 3 of the registration: the pose and shape fit (Gauss-Newton with
Levenberg-Marquardt damping on the pose and shape unknowns) and its residuals and
priors."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from perfcap.articulated import (
    N_UNKNOWNS,
    ArticulatedState,
    apply_update,
    vertex_normals,
)
from perfcap.body import forward_kinematics
from perfcap.hull import winding
from perfcap.register.subject import (
    FORWARD,
    LEFT,
    LIMB_JOINTS,
    LIMBS,
    UP,
    J,
    Observation,
    Subject,
    limb_hinges,
    pose,
    shape_subject,
    thigh_front,
)
from perfcap.rotations import log_so3
from perfcap.shape import PARAMETER_RANGES, SEGMENTS, Shape
from perfcap.silhouette import contour_terms
from perfcap.skeleton import PARENTS, PART_JOINTS

if TYPE_CHECKING:
    from perfcap.register import RegisterOptions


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
    uncovered_weight: float = 1.0,
) -> list[tuple[str, tuple]]:
    """The two-sided silhouette residuals at the posed mesh
    (:func:`perfcap.silhouette.contour_terms`, gated at ``options.gate`` of the median
    silhouette size)."""
    gate = float(options.gate * np.median(obs.sizes))
    # A closed mesh's silhouette is its camera-facing triangles' alone: half the drawing.
    sign = winding(posed, faces)
    return contour_terms(
        obs.fields, posed, normals, faces, options.silhouette_px, gate, uncovered_weight, sign
    )


def hull_term(
    obs: Observation,
    posed: np.ndarray,
    normals: np.ndarray,
    weight: float,
    gate: float,
    outside_only: bool = False,
) -> tuple:
    """Point-to-plane hull residuals ``n_y . (x_v - y)`` in the offset-direction form.

    With ``outside_only`` only the pairs whose vertex lies beyond the hull (``s > 0``)
    count. The hull contains the subject, so a vertex inside it is no evidence; paired
    both ways, the hull's phantom volume (between the legs, under the arms, in a bent
    body's concavities) pulls the body fatter and its joints off.
    """
    query, match = hull_pairs(obs, posed, normals, gate)
    n = obs.hull_normals[query]
    s = np.einsum("ij,ij->i", posed[match] - obs.hull_points[query], n)
    w = np.full(len(query), weight / max(len(obs.hull_points), 1))  # a mean over the samples
    if outside_only:
        keep = s > 0
        return match[keep], s[keep], n[keep], w[keep]
    return match, s, n, w


#: Independent observations of the shape per view, for :func:`data_shape_prior`: a
#: view's contour residuals are correlated along the contour, and a piece about one side
#: of one body part long (ten parts, most seen from two sides) moves together.
CONTOUR_PIECES = 16


def data_shape_prior(terms: dict, views: int, cap: float) -> float:
    """Weight of the shape prior from the fit's own silhouette residuals.

    The silhouette energies are mean squared contour distances (m^2); once the pose is
    found, their sum is the spread the data leave unexplained, the variance of a
    Gaussian likelihood. Weighed against a mean of ``n`` independent observations, a
    prior of unit-variance terms takes that variance over ``n``; here ``n`` is
    :data:`CONTOUR_PIECES` per view. Clean views let the shape follow them; noisy or
    few views keep it nearer the average.

    Measured on ``benchmarks/bench_register.py``'s first frames: one observation per
    view kept the shape too near the average (8 clean views: 3.3-5.6 mm against
    1.0-4.2 mm); 4 and 16 per view did alike; 256 let a bent body's stature drift (bend,
    8 views: 4.0 -> 7.4 mm).

    Parameters
    ----------
    terms : dict
        Energies of the fit's terms (``outside`` and ``uncovered`` are read), m^2.
    views : int
        Views seeing the subject.
    cap : float
        Largest weight (``RegisterOptions.shape_prior``).

    Returns
    -------
    float, m^2 per squared prior standard deviation
    """
    spread = float(terms.get("outside", 0.0) + terms.get("uncovered", 0.0))
    return min(cap, spread / (max(views, 1) * CONTOUR_PIECES))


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
    """Twist of each limb joint's local rotation about its bone, radians, (8,): for
    each limb of :data:`LIMBS`, its upper joint (hip, shoulder) then its middle one."""
    joints, axes = prior_axes(rest_joints)[:2]
    return np.einsum("ja,ja->j", log_so3(state.local_rotations[joints]), axes)


#: Weight of an upper joint's twist prior (hip, shoulder) relative to ``twist``. A
#: thigh's or upper arm's roll turns the bent limb below it, so the silhouettes see it
#: wherever the knee or elbow bends; crossed arms roll each upper arm 50-65 degrees.
#: At full weight the fit left the upper arms unrolled and swung the forearms off their
#: elbow hinges, then lengthened the forearms to fill the silhouettes (crossed arms on
#: 8 clean views from the true pose and shape: 4.3 mm, forearm scale 1.09 for 1.02).
#: A little weight still holds the roll of a straight limb, which nothing shows.
UPPER_TWIST = 0.02


def hinge_axes(rest_joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Knees and elbows, and the axis about which each may not turn, rest pose.

    Each middle joint flexes about its hinge (:func:`perfcap.register.subject.limb_hinges`)
    and twists about its lower bone; the third axis, normal to both, is the one
    returned: a knee or elbow does not turn sideways.

    Parameters
    ----------
    rest_joints : (15, 3) float, metres

    Returns
    -------
    joints : (4,) int
        The middle joints of :data:`LIMBS`.
    axes : (4, 3) float
        Unit axes, rest frame.
    """
    middle, end = LIMB_JOINTS[:, 1], LIMB_JOINTS[:, 2]
    off = np.cross(limb_hinges(rest_joints), rest_joints[end] - rest_joints[middle])
    return middle, off / np.linalg.norm(off, axis=1, keepdims=True)


def hinge_angles(state: ArticulatedState, rest_joints: np.ndarray) -> np.ndarray:
    """How far each knee and elbow turns off its hinge (:func:`hinge_axes`): the
    component of its local rotation along the axis that is neither its flexion nor its
    twist, radians, (4,)."""
    joints, axes = prior_axes(rest_joints)[2:]
    return np.einsum("ja,ja->j", log_so3(state.local_rotations[joints]), axes)


def prior_axes(rest_joints: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_twist_axes` and :func:`hinge_axes` of a rest skeleton, computed once per
    skeleton: the priors' forward differences evaluate them about 30 times an iteration
    with the same rest joints (:func:`prior_residuals` 764 -> 551 us a call).

    Returns
    -------
    twist_joints : (8,) int
    twist_axes : (8, 3) float
    hinge_joints : (4,) int
    hinge_axes : (4, 3) float
        Read-only arrays.
    """
    return _prior_axes(np.ascontiguousarray(rest_joints, dtype=np.float64).tobytes())


@lru_cache(maxsize=32)
def _prior_axes(rest_bytes: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rest = np.frombuffer(rest_bytes, dtype=np.float64).reshape(-1, 3)
    out = (*_twist_axes(rest), *hinge_axes(rest))
    for array in out:
        array.flags.writeable = False
    return out


#: Per-joint factors of the twist prior, in :func:`twist_angles` order.
TWIST_SCALE = np.tile([UPPER_TWIST, 1.0], len(LIMBS))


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
            # A knee bends backwards only, whichever way the thigh points.
            front = thigh_front(upper)
            out.append(max(0.0, lower @ front - 0.25) if front is not None else 0.0)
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
    """Stacked prior residuals: limb twists (the upper joints' at :data:`UPPER_TWIST`
    of the weight), knees and elbows off their hinges, joint limits and, when fitting
    shape, the shape prior."""
    parts = [
        np.sqrt(options.twist * TWIST_SCALE) * twist_angles(state, subject_joints),
        np.sqrt(options.hinge) * hinge_angles(state, subject_joints),
        np.sqrt(options.limits) * limit_violations(state, subject_joints),
    ]
    if fit_shape:
        parts.append(_shape_prior(beta, options))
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


def _evaluate(subject, state, obs, options, lam_hull, gate, fit_shape, beta, late=False):
    """Posed mesh and residuals at a state (``late``: the hull term outside only)."""
    posed, joints = pose(subject, state)
    normals = vertex_normals(posed, subject.faces)
    parts = silhouette_terms(obs, posed, normals, subject.faces, options, options.uncovered_weight)
    if lam_hull > 0:
        parts.append(("hull", hull_term(obs, posed, normals, lam_hull, gate, late)))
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
        # In the second half the pose is found: the hull only bounds the body from
        # outside, and the shape prior weighs as much as the silhouettes leave unexplained.
        late = it >= options.iterations // 2
        if fit_shape and it == options.iterations // 2 and energy_terms:
            weight = data_shape_prior(energy_terms, len(obs.fields), options.shape_prior)
            options = replace(options, shape_prior=weight)
        posed, joints, normals, res, prior = _evaluate(
            subject, state, obs, options, lam_hull, gate, fit_shape, beta, late
        )
        energy = res.energy() + float(prior @ prior)
        energy_terms = dict(res.terms, prior=float(prior @ prior))
        if len(res.vertex) == 0:
            break
        sw = np.sqrt(res.weight)
        r = sw * res.offset
        Jp = residual_rows(subject, state, joints, res) * sw[:, None]
        blocks = [Jp]
        release_shape = fit_shape and it >= options.iterations // 4
        if fit_shape:
            trials = shape_trials(subject, beta)
            blocks.append(shape_columns(trials, state, posed, res) * sw[:, None])
        Jr = np.hstack(blocks)
        # Prior Jacobian by forward differences (cheap: a few small rotations).
        prior_fn = _prior_function(subject, beta, options, fit_shape, state)
        columns = np.concatenate([PRIOR_COLUMNS, np.arange(n_pose, n)])
        Jpr = _numeric_jacobian(prior_fn, np.zeros(n), prior, columns)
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


def shape_trials(subject: Subject, beta: np.ndarray) -> list[tuple[float, Subject]]:
    """The subject with each fitted shape parameter moved by its finite-difference
    step (:data:`SHAPE_STEP`): ``(step, subject)`` in :data:`SHAPE_FIT` order."""
    out = []
    for k, name in enumerate(SHAPE_FIT):
        h = SHAPE_STEP.get(name, 1e-2)
        b2 = beta.copy()
        b2[k] += h
        out.append((h, shape_subject(vector_shape(b2, subject.shape))))
    return out


def shape_columns(
    trials: list[tuple[float, Subject]],
    state: ArticulatedState,
    posed: np.ndarray,
    res: Residuals,
) -> np.ndarray:
    """Jacobian columns of the residuals w.r.t. the shape, ``(m, len(SHAPE_FIT))``, by
    forward differences of the posed vertices along each residual's direction."""
    cols = []
    for h, trial in trials:
        moved, _ = pose(trial, state)
        dx = (moved[res.vertex] - posed[res.vertex]) / h
        cols.append(np.einsum("ij,ij->i", dx, res.direction))
    return np.column_stack(cols)


def fit_shape_frames(
    subject: Subject,
    states: list[ArticulatedState],
    observations: list[Observation],
    options: RegisterOptions,
    iterations: int,
) -> tuple[Subject, list[ArticulatedState], dict]:
    """Refine one shape and every frame's pose jointly over several frames.

    One frame leaves joints inside straight limbs undetermined (a knee can slide along a
    straight leg); frames where the limbs bend pin them. The terms are those of the
    second half of :func:`fit_pose_shape` (silhouettes, the hull outside only at a
    tenth of its weight, floor, priors), summed over the frames; the shape prior
    weighs the frames' unexplained silhouette energy over all their views
    (:func:`data_shape_prior`), capped at ``options.shape_prior``.

    Parameters
    ----------
    subject : Subject
        The shape-space subject (``shape`` set) fitted to the first frame.
    states : list of ArticulatedState
        A pose per frame, fitted to it with ``subject``.
    observations : list of Observation
        The frames, in the order of ``states``.
    options : RegisterOptions
    iterations : int
        Gauss-Newton iterations.

    Returns
    -------
    subject : Subject
    states : list of ArticulatedState
    terms : dict
        Energies of the last evaluation, summed over the frames.
    """
    k = len(states)
    n_pose = N_UNKNOWNS
    n_shape = len(SHAPE_FIT)
    n = k * n_pose + n_shape
    beta = shape_vector(subject.shape)
    gate = 10.0 * subject.mean_edge
    lam_hull = 0.1 * options.lambda_hull
    views = sum(len(o.fields) for o in observations)
    mu = 1e-3
    terms: dict = {}
    states = list(states)
    p_shape = slice(k * n_pose, n)
    sigma = np.array([SHAPE_SIGMA[name] for name in SHAPE_FIT])
    for _ in range(iterations):
        evals = [
            _evaluate(subject, state, obs, options, lam_hull, gate, False, beta, True)
            for state, obs in zip(states, observations, strict=True)
        ]
        terms = {}
        for e in evals:
            for name, value in e[3].terms.items():
                terms[name] = terms.get(name, 0.0) + value
        weight = data_shape_prior(terms, views, options.shape_prior)
        opts = replace(options, shape_prior=weight)
        shape_prior = _shape_prior(beta, opts)
        energy = sum(e[3].energy() + float(e[4] @ e[4]) for e in evals) + float(
            shape_prior @ shape_prior
        )
        trials = shape_trials(subject, beta)
        H = np.zeros((n, n))
        g = np.zeros(n)
        anchors = []
        for f, (state, (posed, joints, _, res, prior)) in enumerate(
            zip(states, evals, strict=True)
        ):
            sw = np.sqrt(res.weight)
            r = sw * res.offset
            Jp = residual_rows(subject, state, joints, res) * sw[:, None]
            Js = shape_columns(trials, state, posed, res) * sw[:, None]
            prior_fn = _prior_function(subject, beta, opts, False, state)
            Jpr = _numeric_jacobian(prior_fn, np.zeros(n_pose), prior, PRIOR_COLUMNS)
            p = slice(f * n_pose, (f + 1) * n_pose)
            s = p_shape
            H[p, p] += Jp.T @ Jp + Jpr.T @ Jpr
            H[p, s] += Jp.T @ Js
            H[s, p] += Js.T @ Jp
            H[s, s] += Js.T @ Js
            g[p] += Jp.T @ r + Jpr.T @ prior
            g[s] += Js.T @ r
            anchors.append(posed[res.vertex])
        # The shape prior is linear in beta: its Jacobian is diag(sqrt(w) / sigma).
        H[p_shape, p_shape] += np.diag(weight / sigma**2)
        g[p_shape] += np.sqrt(weight) * shape_prior / sigma
        D = np.diag(H) + 1e-9 * max(float(np.mean(np.diag(H))), 1e-30)
        accepted = False
        for _ in range(8):
            step = np.linalg.solve(H + mu * np.diag(D), -g)
            new_beta = beta + step[p_shape]
            new_subject = shape_subject(vector_shape(new_beta, subject.shape))
            new_beta = shape_vector(new_subject.shape)
            new_states = [
                apply_update(st, step[f * n_pose : (f + 1) * n_pose], subject.joints)
                for f, st in enumerate(states)
            ]
            e_new = float(np.sum(_shape_prior(new_beta, opts) ** 2))
            for st, (_, _, _, res, _), anchor in zip(new_states, evals, anchors, strict=True):
                moved, _ = pose(new_subject, st)
                rr = res.offset + np.einsum("ij,ij->i", moved[res.vertex] - anchor, res.direction)
                pr = prior_residuals(st, new_beta, new_subject.joints, opts, False)
                e_new += float(np.sum(res.weight * rr**2) + pr @ pr)
            if np.isfinite(e_new) and e_new <= energy:
                accepted = True
                break
            mu *= 10.0
        if not accepted:
            break
        mu = max(mu / 3.0, 1e-9)
        subject, states, beta = new_subject, new_states, new_beta
    return subject, states, terms


def _shape_prior(beta: np.ndarray, options) -> np.ndarray:
    """The shape prior's residuals ``sqrt(w) (beta - mean) / sigma``."""
    mean = np.array([_SHAPE_MEAN[n] for n in SHAPE_FIT])
    sigma = np.array([SHAPE_SIGMA[n] for n in SHAPE_FIT])
    return np.sqrt(options.shape_prior) * (beta - mean) / sigma


def _prior_function(subject, beta, options, fit_shape, state):
    """The prior residuals as a function of a step vector (for its Jacobian)."""
    n_pose = N_UNKNOWNS

    def f(step: np.ndarray) -> np.ndarray:
        s = apply_update(state, step[:n_pose], subject.joints)
        b = beta + step[n_pose:] if fit_shape else beta
        return prior_residuals(s, b, subject.joints, options, fit_shape)

    return f


def prior_columns() -> np.ndarray:
    """The pose unknowns the twist and limit priors depend on, indices into the 48.

    A limb's twist is its joint's local rotation, which only that joint's update
    changes (updates are left-multiplied global rotations, :func:`apply_update`); its
    limits are bone directions in the pelvis's frame, which the updates of the limb's
    upper and middle joints and of their ancestors below the pelvis change. The root's
    translation and rotation move the whole body and leave both alone, as do the end
    joints (wrists, ankles) and the head.
    """
    joints = set()
    for upper, middle, _ in LIMBS:
        for j in (J[upper], J[middle]):
            while j > 0:
                joints.add(j)
                j = int(PARENTS[j])
    return np.array([3 + 3 * j + a for j in sorted(joints) for a in range(3)], dtype=np.int64)


PRIOR_COLUMNS = prior_columns()
"""The pose unknowns of :func:`prior_columns`; the prior Jacobian's other pose columns
are zero, so its forward differences skip them."""


def _numeric_jacobian(
    f, x0: np.ndarray, f0: np.ndarray, columns: np.ndarray, h: float = 1e-6
) -> np.ndarray:
    """Forward-difference Jacobian of a vector function in ``columns`` (others zero)."""
    out = np.zeros((len(f0), len(x0)))
    for k in columns:
        x = x0.copy()
        x[k] += h
        out[:, k] = (f(x) - f0) / h
    return out
