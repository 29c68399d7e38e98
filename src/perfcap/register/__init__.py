"""First-frame registration: the built-in body fitted to one frame's hull and silhouettes.

A recording comes with calibration and silhouettes only; tracking needs a rigged model
registered to the first frame. This module makes one from the shape space of
:mod:`perfcap.shape`, with no keypoints and no user input, in five steps:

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
   weak point-to-plane term that fades over the iterations and, once the pose is found
   (the second half), only holds vertices from leaving it; priors keep the limbs
   untwisted, knees and elbows on their hinges and the shape near MakeHuman's average,
   weighed by what the silhouettes leave unexplained
   (:func:`perfcap.register.fit.data_shape_prior`).
4. **Shape over frames** (:func:`fit_over_frames`): one frame leaves a joint inside a
   straight limb to the shape prior, so the pose is carried over later frames (every
   ``shape_stride``-th, ``shape_frames`` in all, each fitted from the last with the
   shape fixed) and then one shape and all the poses are fitted jointly
   (:func:`perfcap.register.fit.fit_shape_frames`). The caller observes those frames
   (:func:`observe`); without them the registered frame's shape stays.
5. **Free-form refinement** (:func:`refine_registered_surface`): a smooth
   displacement of every vertex toward the same two-sided silhouette residuals
   (Laplacian smoothness, sparse least squares), so that loose clothes, a skirt or hair
   become the subject's shape. The skinning weights stay those of the body. By default
   toward the registered frame's silhouettes; ``refine_frames`` takes one displacement
   toward all the shape frames' (skinned into each), which outvotes noise that changes
   from frame to frame but blurs clothes that move over the body.

The result (:class:`Registration`) is a reference model in the first frame's pose
(tracking mesh, 15 joints, skinning weights), its rest-pose version, the fitted shape and
pose, and its silhouette overlap per view. :func:`register_pose` is the pose-only variant
(known subject) used to recover a frame whose tracking was lost.

Failures that leave nothing plausible to fit are :class:`perfcap.errors.InputError` with
one line naming the frame and what failed (fewer than 3 views see the subject, a hull
too small or too large for a person, no pose explaining the silhouettes).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from perfcap.articulated import ArticulatedState
from perfcap.cameras import Camera
from perfcap.errors import InputError
from perfcap.hull import winding
from perfcap.refinement import refine_over_frames
from perfcap.register.fit import (
    PoseShapeFit,
    fit_pose_shape,
    fit_shape_frames,
    limit_violations,
)
from perfcap.register.search import (
    Hypothesis,
    bone_radii,
    search_limbs,
    search_pose,
    search_score,
    search_views,
)
from perfcap.register.subject import (
    STATURE_GUESS,
    UP_VECTORS,
    Observation,
    Subject,
    canonical_subject,
    moved_onto,
    observe,
    pose,
    shape_subject,
    skinning_matrices,
    state_from_joints,
    unpose,
)
from perfcap.shape import Shape

__all__ = [
    "UP_VECTORS",
    "Observation",
    "RegisterOptions",
    "Registration",
    "Subject",
    "canonical_subject",
    "fit_over_frames",
    "later_frames",
    "moved_onto",
    "observe",
    "refine_registered_surface",
    "register_frame",
    "register_pose",
    "repose",
    "shape_subject",
    "state_from_joints",
    "unpose",
    "view_overlaps",
]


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
        Weight of the hull term at the start of the fit (it fades to a tenth; in the
        second half it only pulls in vertices outside the hull).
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
        data terms are mean squared contour distances in m^2); a hip's or shoulder's
        twist weighs :data:`perfcap.register.fit.UPPER_TWIST` of it.
    hinge : float
        Weight of the prior against a knee or elbow turning off its hinge, neither
        flexing nor twisting (:func:`perfcap.register.fit.hinge_angles`), m^2 per
        rad^2.
    shape_prior : float
        Largest weight of the shape prior, m^2 per squared prior standard deviation.
        Once the pose is found the weight is the silhouettes' unexplained energy over
        16 pieces of contour per view when that is smaller
        (:func:`perfcap.register.fit.data_shape_prior`).
    limits : float
        Weight of the joint-limit prior (:func:`limit_violations`), m^2 per unit of
        violation squared.
    shape : bool
        Fit the shape (False: keep the subject's, pose only).
    shape_frames : int
        Frames whose poses and the one shape are fitted jointly, the registered frame
        and those after it (1: the registered frame alone); see :func:`fit_over_frames`.
    shape_stride : int
        Frames between two of them; the pose is carried from one to the next, so the
        motion between them must stay small.
    refine_iterations : int
        Free-form refinement passes (0: none).
    refine_frames : bool
        Refine the surface toward the silhouettes of all the frames the shape was fitted
        to (False: the registered frame's alone); see :func:`refine_registered_surface`.
    smoothness : float
        Weight of the Laplacian smoothness of the refinement's displacement, relative
        to the data.
    max_overlap : float, percent
        A best fit with a larger mean overlap error is no plausible registration.
    consistent_silhouettes : bool
        Refine the surface toward each silhouette without the pixels farther than a
        voxel from the visual hull's projection (:func:`perfcap.silhouette.hull_consistent`:
        what one camera alone sees, a blob or a shadow, which the refinement's free
        vertices would otherwise make the subject's shape). The search and the fit see
        the silhouettes as observed: given the cleaned ones too, 4 of 21 noisy 4-view
        first frames went from under 30 mm to 37-88 mm (the ranking of poses there is
        that sensitive).
    seed : int
        Seed of the hull subsample.
    """

    search_px_per_edge: float = 1.0
    headings: int = 12
    pitches: tuple[float, ...] = (0.0, 20.0, 40.0, 60.0, 80.0)
    hypotheses: int = 6
    fits: int = 4
    rounds: int = 2
    iterations: int = 15
    lambda_hull: float = 1.0
    silhouette_px: float = 2.0
    gate: float = 0.15
    uncovered_weight: float = 0.5
    twist: float = 2.5e-5
    hinge: float = 2.5e-4
    shape_prior: float = 4e-6
    limits: float = 1e-3
    shape: bool = True
    shape_frames: int = 7
    shape_stride: int = 3
    refine_iterations: int = 4
    refine_frames: bool = False
    smoothness: float = 4.0
    max_overlap: float = 25.0
    consistent_silhouettes: bool = True
    seed: int = 0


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
    shape_frames : list of int
        The frames the shape was fitted to (:func:`fit_over_frames`).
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
    shape_frames: list = field(default_factory=list)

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
    later: list[Observation] = (),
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
    later : list of Observation, optional
        Later frames (:func:`observe`, every ``options.shape_stride``-th), whose poses
        refine the shape with the registered frame's (:func:`fit_over_frames`).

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
        options.consistent_silhouettes,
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
    states, observations = [best.state], [obs]
    if later and options.shape and options.shape_frames > 1:
        best, states, observations = fit_over_frames(best, obs, list(later), options, best_overlap)
    seconds["frames"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    shape_frames = [o.frame for o in observations]
    if not options.refine_frames:
        states, observations = states[:1], observations[:1]
    fields = [o.refine_fields for o in observations]
    vertices = refine_registered_surface(best.subject, states, fields, options)
    rest, rest_joints = unpose(best.subject, best.state, vertices)
    seconds["refine"] = time.perf_counter() - t0
    overlap = view_overlaps(obs.cameras, obs.masks, vertices, best.subject.faces)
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
        shape_frames=shape_frames,
    )


def refine_registered_surface(
    subject: Subject,
    states: list[ArticulatedState],
    fields: list[list],
    options: RegisterOptions,
) -> np.ndarray:
    """The registered frame's surface refined toward the silhouettes of the given frames.

    One displacement of the registered frame's surface (the first state), skinned into
    every other frame (:func:`perfcap.refinement.refine_over_frames`, with each frame's
    skinning relative to the registered frame's): what all the frames show becomes the
    shape, what one frame's silhouettes alone show (a blob, a rim its pose leaves a
    little off) is outvoted. With one frame it is
    :func:`perfcap.refinement.refine_surface` of the registered frame.

    Parameters
    ----------
    subject : Subject
    states : list of ArticulatedState
        The registered frame's pose, then the other frames'.
    fields : list of lists of perfcap.silhouette.DistanceField
        The same frames' silhouettes (:attr:`Observation.refine_fields`).
    options : RegisterOptions

    Returns
    -------
    (V, 3) float64, metres
        The registered frame's refined vertices (posed by ``states[0]``).
    """
    if options.refine_iterations <= 0:
        return pose(subject, states[0])[0]
    posed = [pose(subject, s)[0] for s in states]
    blends = [None] * len(states)
    if len(states) > 1:  # the registered frame alone needs no skinning matrices
        first = np.linalg.inv(skinning_matrices(subject, states[0])[0])
        blends[1:] = [skinning_matrices(subject, s)[0] @ first for s in states[1:]]
    _, moved = refine_over_frames(
        posed,
        blends,
        subject.faces,
        fields,
        options.refine_iterations,
        options.smoothness,
        options.silhouette_px,
        options.gate,
        sign=winding(posed[0], subject.faces),
    )
    return moved[0]


#: A later frame whose carried pose fits this much worse than the registered frame
#: (mean overlap error, times and percentage points) ends the chain of
#: :func:`fit_over_frames`: its pose is lost and would bend the shape.
CHAIN_OVERLAP = (2.0, 2.0)


#: Gauss-Newton iterations of the joint shape fit over the frames.
FRAME_ITERATIONS = 6


def later_frames(frames: list[int], frame: int, count: int, stride: int) -> list[int]:
    """The frames after ``frame`` whose poses refine the shape: every ``stride``-th of
    the dataset's ``frames`` (sorted), ``count - 1`` of them at most."""
    index = frames.index(frame)
    return list(frames[index + stride : index + stride * count : stride][: max(count - 1, 0)])


def fit_over_frames(
    best: PoseShapeFit,
    obs: Observation,
    later: list[Observation],
    options: RegisterOptions,
    overlap: float,
) -> tuple[PoseShapeFit, list[ArticulatedState], list[Observation]]:
    """Refine the shape over the registered frame and later ones.

    One frame leaves a joint inside a straight limb undetermined: the silhouettes of a
    straight leg are the same for a knee a little higher or lower, and the shape prior
    decides. Later frames, where the limbs bend, pin it. The registered pose is carried
    from frame to frame (each pose fitted from the last, the shape fixed) until one fits
    much worse than the registered frame (:data:`CHAIN_OVERLAP`); then one shape and all
    the poses are fitted jointly (:func:`perfcap.register.fit.fit_shape_frames`).

    Parameters
    ----------
    best : PoseShapeFit
        The registered frame's fit (a shape-space subject).
    obs : Observation
        The registered frame.
    later : list of Observation
        Later frames, in order.
    options : RegisterOptions
    overlap : float, percent
        The registered frame's mean overlap error.

    Returns
    -------
    fit : PoseShapeFit
        The registered frame's fit with the refined shape.
    states : list of ArticulatedState
        The pose of each frame the shape was fitted to, the registered frame's first.
    observations : list of Observation
        Those frames.
    """
    states, observations = [best.state], [obs]
    joints = best.joints
    bound = max(CHAIN_OVERLAP[0] * overlap, overlap + CHAIN_OVERLAP[1])
    for o in later:
        fit = fit_pose_shape(best.subject, moved_onto(best.subject, joints, o), o, options, False)
        if _mean_overlap(o, fit) > bound:
            break
        states.append(fit.state)
        observations.append(o)
        joints = fit.joints
    if len(states) == 1:
        return best, states, observations
    subject, states, terms = fit_shape_frames(
        best.subject, states, observations, options, FRAME_ITERATIONS
    )
    posed, joints = pose(subject, states[0])
    refined = PoseShapeFit(subject, states[0], posed, joints, best.energy, terms, best.iterations)
    return refined, list(states), observations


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
