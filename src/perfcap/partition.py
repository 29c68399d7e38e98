"""Partition: sort the hull points of a frame into rigid body parts (the paper's contribution).

A classifier is trained on the previous frame's fitted vertex positions (feature: xyz in
metres; label: the vertex's part, a non-leaf joint index; at the first frame the
reference mesh) and gives each hull point of the current frame a part and a posterior
``p``. The points are then grouped (DESIGN.md section 6):

- ``p > bone`` (0.9): on a bone, group 0, subsampled to ``keep_fraction`` (30 %) per part;
- ``joint < p <= bone`` (0.5-0.9): near a joint, group 1, all kept;
- ``p <= joint``: outlier, group 2, dropped.

The posterior alone is blind to *phantom* volume, the parts of a visual hull that no
camera could carve away (between crossed arms and the chest, with few views): such a
point lies on one side of the previous fit and its neighbourhood is not ambiguous, so
every classifier measured gives it a high posterior. A second criterion therefore drops
a hull point that is farther from the previous fit than the frame's motion can explain:
farther than ``distance_factor * e + m`` from the nearest previous vertex, with ``e`` the
model's mean edge length (the vertices sample the surface only to about ``e / sqrt(3)``)
and ``m`` the observed per-frame motion of that vertex (``|fit(f-1) - fit(f-2)|``, see
:func:`observed_motion`). ``distance_factor = 0`` or None switches the criterion off. At
the first tracked frame the workflow allows no motion (``m = 0``): the reference is that
frame's pose, and hull points of a limb that did move are kept by the support test
(:func:`unexplained_support`). With the criterion off there, the phantom volume of a
4-view hull around a guarding forearm pulled the wrist 12 cm off at the first frame of a
still subject. Such points get part -1 (they belong to no part); their ``prob`` stays the
classifier's posterior.

Classifiers (option ``classifier``)
-----------------------------------
``knn``
    Label transfer from the ``neighbours`` (10) nearest previous vertices (scipy
    ``cKDTree``), votes weighted by inverse distance; the posterior is the winning part's
    share of the weight. No training beyond building the tree.
``svm_linear_platt``
    The paper's: a linear SVM, one-vs-one, Platt-scaled pairwise probabilities coupled
    into a posterior (libsvm through scikit-learn's ``SVC(kernel="linear",
    probability=True, decision_function_shape="ovo")``), on standardised coordinates.
``random_forest``
    scikit-learn's random forest (``forest_trees`` trees, seeded); the posterior is the
    mean of the trees' leaf class fractions.

Default: ``knn``, chosen by ``benchmarks/bench_partition.py`` (synthetic jumping jacks and
crossed arms at 30 fps, 8 ring views and the 4 HumanEva corner views, 1024x768, 1 cm
voxels, six frames each; previous fit = the ground truth of frame f-1 at the tracking
model's 5000 vertices). Over those sequences:

- accuracy on hull points within 1 cm of the true surface: knn 97.8-98.9 %, random
  forest 97.2-98.3 %, linear SVM 96.4-97.2 % (a linear boundary between two parts cannot
  follow a bent limb); over all hull points knn stays at 97.4-98.7 % while the forest
  falls to 86-97 % and the SVM to 93-96 % on the phantom volume;
- ``partition_frame`` on 10000 hull points: knn 0.03-0.05 s, forest 0.2-0.3 s, SVM 0.3-0.5 s
  (Platt scaling trains five more SVMs by cross-validation);
- phantom points (farther than 3 cm from the true surface) caught by the posterior alone:
  knn 0-0.5 %, SVM 3-14 %, forest 14-50 % (at the price of 0.5-1.2 % of the true surface
  dropped). With the distance criterion every classifier catches 49-98 % of them (the
  8-view jumping-jack phantoms are shallow, 3-4 cm); knn's outlier group is then 86-100 %
  phantom and holds at most 0.01 % of the true surface, while the SVM's and the forest's
  posteriors keep rejecting 0.5-1.2 % of the true surface near joints (outlier precision
  41-66 % with 8 views).

``neighbours = 10``: fewer neighbours are as accurate (k = 3-5: +0.1 %) but leave
almost no near-joint band (3-9 % of the points in group 1 against 6-11 %); more
neighbours blur it (k = 40: -0.5 % accuracy). On these frames ``distance_factor = 1.5`` is
the knee of the trade-off: at 1.25 the share of the true surface dropped grows to
0.02-0.4 %, at 1.0 to 0.2-2.3 %, while at 2.0 the phantom recall falls by 9-61 points.
Tracking takes 1.0 (the default) all the same, because a tracked previous fit feeds the
phantom it keeps back into the next frame. A boxer holding a guard still on 4 noisy
views (phantom volume between the forearm and the face): at 1.5, 45 % of the forearm's
targets were phantom at the first tracked frame; the fit slid toward them, the next
partition (from that fit) kept more, 71 % at the fourth frame, and the wrist ended
14 cm off for 14 frames. At 1.0 the wrist stays within a few cm there (the first frames:
2 / 21 / 29 / 45 mm against 13 / 64 / 96 / 142 mm). The true surface it drops lies between
the previous vertices, where the rest of the surface holds the fit.
Without the motion term the criterion drops 4.6-6.2 % of the true surface in jumping
jacks (hands move up to 15 cm per frame).
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from perfcap.errors import InputError
from perfcap.io import load_npz, save_npz
from perfcap.skeleton import PART_JOINTS

METHODS: tuple[str, ...] = ("knn", "svm_linear_platt", "random_forest")
"""Classifiers accepted by :func:`train_classifier`."""

DEFAULTS: dict[str, Any] = {
    "classifier": "knn",
    "bone": 0.9,
    "joint": 0.5,
    "keep_fraction": 0.3,
    "distance_factor": 1.0,
    "neighbours": 10,
    "forest_trees": 50,
}
"""Default options of :func:`partition_frame` (the ``partition`` config section, whose
``support`` key says whether the stages compute :func:`unexplained_support`)."""

SUPPORT_LIMIT = 0.5
"""Largest share of a frame's hull points that :func:`unexplained_support` may exempt
from the distance criterion. A limb that moved is a small share (a punching forearm
under 10 %); when most of the hull lies where the previous fit explains nothing, the
subject jumped or the track is lost: the points stay outliers, so that the tracker
reports it and the frame is registered again (``track.recover``)."""

GROUP_BONE, GROUP_JOINT, GROUP_OUTLIER = 0, 1, 2
"""Values of the ``group`` array."""

TARGET_KEYS: tuple[str, ...] = ("points", "normals", "part", "prob", "group", "keep")
"""Arrays of a targets file, in the order they are written."""

NO_PART = -1
"""``part`` of a point that belongs to no part (rejected by the distance criterion)."""

MIN_DISTANCE = 1e-6
"""Metres: floor of a neighbour's distance in the inverse-distance vote, so that a hull
point on a vertex gets a finite (dominant) weight instead of a division by zero."""

ONE_RING = 6
"""Neighbours averaged by :func:`estimate_mean_edge`: a regular triangle mesh has six."""


@dataclass(frozen=True)
class Classifier:
    """A part classifier trained on one fit.

    Attributes
    ----------
    method : str
        One of :data:`METHODS`.
    classes : (C,) int64
        Part labels (non-leaf joint indices) seen in training, sorted.
    tree : cKDTree
        Over the training vertices; used by ``knn`` and by the distance criterion.
    labels : (T,) int64
        Training label of each of the T labelled vertices, as an index into ``classes``.
    vertex_index : (T,) int64
        Index of each training vertex among the V given (unlabelled ones are left out).
    n_vertices : int
        V.
    neighbours : int
        Neighbours voting in ``knn``.
    model : object or None
        The fitted scikit-learn estimator (``svm_linear_platt``, ``random_forest``).
    centre, scale : (3,) float
        Standardisation of the coordinates fed to ``model``.
    """

    method: str
    classes: np.ndarray
    tree: cKDTree
    labels: np.ndarray
    vertex_index: np.ndarray
    n_vertices: int
    neighbours: int
    model: Any = None
    centre: np.ndarray | None = None
    scale: np.ndarray | None = None


def _check_vertices(vertices: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate a fit's vertices and labels; return them as float64 and int64."""
    vertices = np.asarray(vertices, dtype=np.float64)
    labels = np.asarray(labels)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"previous vertices must have shape (V, 3), got {vertices.shape}")
    if labels.shape != (len(vertices),) or not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(
            f"previous labels must be {len(vertices)} integers, got {labels.dtype} {labels.shape}"
        )
    if not np.all(np.isfinite(vertices)):
        raise ValueError("previous vertices must be finite")
    labels = labels.astype(np.int64)
    bad = ~np.isin(labels, (NO_PART, *PART_JOINTS))
    if np.any(bad):
        raise ValueError(
            f"previous labels must be part joints {PART_JOINTS} or -1, "
            f"got {np.unique(labels[bad]).tolist()}"
        )
    if np.all(labels == NO_PART):
        raise ValueError("the previous fit has no labelled vertex to train on")
    return vertices, labels


def train_classifier(
    vertices: np.ndarray,
    labels: np.ndarray,
    method: str = DEFAULTS["classifier"],
    seed: int = 0,
    neighbours: int = DEFAULTS["neighbours"],
    forest_trees: int = DEFAULTS["forest_trees"],
) -> Classifier:
    """Train a part classifier on the previous fit.

    Parameters
    ----------
    vertices : (V, 3) float, metres
        Fitted vertex positions of the previous frame (the reference mesh at the first).
    labels : (V,) int
        Part of each vertex (a non-leaf joint index); -1 marks a vertex left out.
    method : str
        One of :data:`METHODS`.
    seed : int
        Seed of the randomised learners (Platt's cross-validation, the forest).
    neighbours : int
        Voting neighbours of ``knn`` (at least 1).
    forest_trees : int
        Trees of ``random_forest``.

    Returns
    -------
    Classifier
    """
    if method not in METHODS:
        raise ValueError(f"unknown classifier {method!r}; known: {', '.join(METHODS)}")
    if int(neighbours) < 1:
        raise ValueError(f"neighbours must be at least 1, got {neighbours}")
    all_vertices, all_labels = _check_vertices(vertices, labels)
    vertex_index = np.flatnonzero(all_labels != NO_PART)
    vertices, labels = all_vertices[vertex_index], all_labels[vertex_index]
    classes, index = np.unique(labels, return_inverse=True)
    base = {
        "classes": classes,
        "tree": cKDTree(vertices),
        "labels": index,
        "vertex_index": vertex_index,
        "n_vertices": len(all_vertices),
        "neighbours": int(neighbours),
    }
    if method == "knn" or len(classes) == 1:
        # One class needs no learner (and libsvm refuses it): every point gets it, p = 1.
        return Classifier(method=method, **base)
    centre = vertices.mean(axis=0)
    scale = np.maximum(vertices.std(axis=0), 1e-12)
    features = (vertices - centre) / scale
    if method == "svm_linear_platt":
        from sklearn.svm import SVC

        model = SVC(
            kernel="linear", probability=True, decision_function_shape="ovo", random_state=seed
        )
        with warnings.catch_warnings():
            # scikit-learn 1.9 deprecates `probability` in favour of its own calibration,
            # which is not libsvm's pairwise Platt coupling; the paper's method is the latter.
            warnings.filterwarnings("ignore", message=".*probability.*", category=FutureWarning)
            model.fit(features, index)
    else:
        from sklearn.ensemble import RandomForestClassifier

        # One thread: stages run in parallel under Snakemake; the seed alone fixes the trees.
        model = RandomForestClassifier(n_estimators=int(forest_trees), random_state=seed, n_jobs=1)
        model.fit(features, index)
    return Classifier(method=method, model=model, centre=centre, scale=scale, **base)


def _knn_posterior(points: np.ndarray, fitted: Classifier) -> np.ndarray:
    """Inverse-distance weighted vote shares, (n, C)."""
    n, n_classes = len(points), len(fitted.classes)
    k = min(fitted.neighbours, fitted.tree.n)
    dist, idx = fitted.tree.query(points, k=k)
    dist, idx = dist.reshape(n, k), idx.reshape(n, k)
    weight = 1.0 / np.maximum(dist, MIN_DISTANCE)
    # bincount over (row, class) cells sums the votes without a loop over points.
    cell = np.arange(n)[:, None] * n_classes + fitted.labels[idx]
    votes = np.bincount(cell.ravel(), weights=weight.ravel(), minlength=n * n_classes)
    votes = votes.reshape(n, n_classes)
    return votes / votes.sum(axis=1, keepdims=True)


def classify(points: np.ndarray, fitted: Classifier) -> tuple[np.ndarray, np.ndarray]:
    """Most probable part of each point and its posterior.

    Parameters
    ----------
    points : (n, 3) float, metres
    fitted : Classifier
        From :func:`train_classifier`.

    Returns
    -------
    part : (n,) int64
        Non-leaf joint index of the most probable part.
    prob : (n,) float64
        Its posterior probability, in [0, 1].
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(points)
    if n == 0 or len(fitted.classes) == 1:
        return np.full(n, fitted.classes[0], dtype=np.int64), np.ones(n)
    if fitted.method == "knn":
        posterior = _knn_posterior(points, fitted)
    else:
        posterior = fitted.model.predict_proba((points - fitted.centre) / fitted.scale)
    best = np.argmax(posterior, axis=1)
    prob = np.clip(posterior[np.arange(n), best], 0.0, 1.0)
    return fitted.classes[best].astype(np.int64), prob


def assign_groups(
    prob: np.ndarray, bone: float = DEFAULTS["bone"], joint: float = DEFAULTS["joint"]
) -> np.ndarray:
    """Group of each point from its posterior.

    Parameters
    ----------
    prob : (n,) float
        Posterior of the assigned part.
    bone : float
        ``prob > bone``: on a bone (group 0).
    joint : float
        ``joint < prob <= bone``: near a joint (group 1); ``prob <= joint``: outlier (2).

    Returns
    -------
    group : (n,) int8
    """
    if not 0.0 <= joint <= bone <= 1.0:
        raise ValueError(f"need 0 <= joint <= bone <= 1, got joint={joint}, bone={bone}")
    prob = np.asarray(prob, dtype=np.float64)
    group = np.full(prob.shape, GROUP_OUTLIER, dtype=np.int8)
    group[prob > joint] = GROUP_JOINT
    group[prob > bone] = GROUP_BONE
    return group


def subsample(
    group: np.ndarray, part: np.ndarray, keep_fraction: float, rng: np.random.Generator
) -> np.ndarray:
    """Which points to keep: a fraction of each part's on-bone points and every near-joint one.

    Parameters
    ----------
    group : (n,) int
        From :func:`assign_groups`.
    part : (n,) int
        Part of each point.
    keep_fraction : float
        Share of each part's on-bone points kept: exactly ``round(keep_fraction * count)``
        (half to even) of the ``count`` points of that part, chosen at random.
    rng : numpy.random.Generator
        Source of the choice.

    Returns
    -------
    keep : (n,) bool
        True for the chosen on-bone points and all near-joint points; outliers never.
    """
    if not 0.0 <= keep_fraction <= 1.0:
        raise ValueError(f"keep_fraction must be in [0, 1], got {keep_fraction}")
    group = np.asarray(group)
    part = np.asarray(part)
    keep = group == GROUP_JOINT
    on_bone = np.flatnonzero(group == GROUP_BONE)
    if len(on_bone) == 0:
        return keep
    # Rank the on-bone points of each part by a random key and keep the lowest ranks.
    key = rng.random(len(on_bone))
    order = np.lexsort((key, part[on_bone]))
    _, start, count = np.unique(part[on_bone][order], return_index=True, return_counts=True)
    rank = np.arange(len(on_bone)) - np.repeat(start, count)
    quota = np.rint(keep_fraction * count).astype(np.int64)
    keep[on_bone[order[rank < np.repeat(quota, count)]]] = True
    return keep


def estimate_mean_edge(vertices: np.ndarray) -> float:
    """Mean edge length of a mesh estimated from its vertices alone.

    The mean distance from each vertex to its :data:`ONE_RING` nearest others (the one-ring
    of a regular triangulation); on the built-in body it is 0.9 times the true mean edge.

    Parameters
    ----------
    vertices : (V, 3) float, metres

    Returns
    -------
    float, metres (0 for fewer than two vertices)
    """
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    if len(vertices) < 2:
        return 0.0
    k = min(ONE_RING, len(vertices) - 1) + 1
    dist, _ = cKDTree(vertices).query(vertices, k=k)
    return float(dist[:, 1:].mean())


def observed_motion(
    prev_vertices: np.ndarray, prev2_vertices: np.ndarray | None = None
) -> np.ndarray:
    """Per-vertex motion of the fit over the last frame, the allowance for this frame's.

    Parameters
    ----------
    prev_vertices : (V, 3) float, metres
        Fit of frame f-1.
    prev2_vertices : (V, 3) float, metres, optional
        Fit of frame f-2 (same topology). None at the first tracked frame, whose
        previous fit is the reference pose of that frame: no motion (module docstring).

    Returns
    -------
    (V,) float, metres
    """
    a = np.asarray(prev_vertices, dtype=np.float64)
    if prev2_vertices is None:
        return np.zeros(len(a))
    b = np.asarray(prev2_vertices, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"fits must have equal shapes (V, 3), got {a.shape} and {b.shape}")
    return np.linalg.norm(a - b, axis=1)


def frame_options(params: dict, motion: np.ndarray | None) -> dict:
    """:func:`partition_frame` options for a frame whose observed motion is ``motion``.

    Without one no distance can be called implausible, and the distance criterion is off
    (the stages pass a zero motion at the first tracked frame instead, module docstring).
    The config's ``support`` switch is the caller's (:func:`support_margin`).
    """
    options = {k: v for k, v in params.items() if k != "support"}
    return options if motion is not None else {**options, "distance_factor": None}


def support_margin(params: dict, mean_edge: float) -> float | None:
    """The growth of :func:`unexplained_support`, metres, or None when it is off.

    Off with ``support: false`` or without a distance criterion (nothing to exempt).
    The margin is what the criterion allows without motion: ``distance_factor`` mean
    edges.
    """
    factor = params.get("distance_factor", DEFAULTS["distance_factor"])
    if not params.get("support", True) or not factor:
        return None
    return float(factor) * float(mean_edge)


def distance_outliers(
    points: np.ndarray,
    fitted: Classifier,
    distance_factor: float | None,
    mean_edge: float,
    motion: float | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Points farther from the previous fit than the frame's motion can explain.

    Parameters
    ----------
    points : (n, 3) float, metres
    fitted : Classifier
        Its tree holds the previous fit's (labelled) vertices.
    distance_factor : float or None
        Multiple of ``mean_edge`` allowed on top of the motion; 0 or None: no outliers.
    mean_edge : float, metres
        Mean edge length of the model.
    motion : float or (V,) float, metres, optional
        Per-frame motion allowance, one value or one per previous vertex (all V given to
        :func:`train_classifier`, e.g. :func:`observed_motion`); None is 0.

    Returns
    -------
    outlier : (n,) bool
    distance : (n,) float64, metres
        Distance of each point to the nearest previous vertex.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    distance, nearest = fitted.tree.query(points, k=1)
    if not distance_factor:
        return np.zeros(len(points), dtype=bool), distance
    allowance = 0.0 if motion is None else np.asarray(motion, dtype=np.float64)
    if np.ndim(allowance) == 1:
        if len(allowance) != fitted.n_vertices:
            raise ValueError(
                f"motion must have one value per previous vertex ({fitted.n_vertices}), "
                f"got {len(allowance)}"
            )
        allowance = allowance[fitted.vertex_index[nearest]]
    return distance > float(distance_factor) * float(mean_edge) + allowance, distance


def unexplained_support(
    points: np.ndarray,
    cameras,
    masks,
    prev_vertices: np.ndarray,
    prev_faces: np.ndarray,
    margin: float,
    sign: int | None = None,
) -> np.ndarray:
    """Hull points that some view sees where the previous fit explains nothing.

    Phantom volume hides behind real parts: in every view it projects onto foreground
    that the body (the previous fit, if tracking holds) already covers. A limb that moved
    far since the last frame shows up in at least one view as foreground nothing covers.
    So a point projecting, in some view, inside the silhouette but outside the previous
    fit's rendering (grown by ``margin``, the distance any part may move unremarked) is a
    true observation, whatever its distance to the previous fit.

    Parameters
    ----------
    points : (n, 3) float, metres
    cameras : sequence of Camera
    masks : sequence of (h, w) bool or None
        The frame's silhouettes (None: a missing view, which supports nothing).
    prev_vertices : (V, 3) float, metres
    prev_faces : (F, 3) int
    margin : float, metres
        Growth of the previous fit's rendering, turned into pixels per view at the
        fit's median depth.
    sign : int, optional
        :func:`perfcap.hull.winding` of the faces if known (its closedness check
        depends on the topology only and is cached by it).

    Returns
    -------
    (n,) bool
    """
    import cv2

    from perfcap.cameras import crop_camera
    from perfcap.hull import winding
    from perfcap.render import face_planes, front_faces, render_silhouette

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    prev_faces = np.asarray(prev_faces, dtype=np.int64)
    support = np.zeros(len(points), dtype=bool)
    # A closed fit's silhouette is drawn from its camera-facing triangles alone.
    if sign is None:
        sign = winding(prev_vertices, prev_faces)
    planes = face_planes(prev_vertices, prev_faces) if sign else None
    for camera, mask in zip(cameras, masks, strict=True):
        if mask is None or not len(points):
            continue
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        if not len(rows):
            continue
        _, depth = camera.project(prev_vertices)
        grow = int(np.ceil(camera.K[0, 0] * margin / max(float(np.median(depth)), 1e-6)))
        # Only pixels inside the silhouette can be unexplained: render and grow the fit in
        # the silhouette's box, widened by the growth (what lies farther cannot reach in).
        y0, y1 = max(rows[0] - grow, 0), min(rows[-1] + grow + 1, mask.shape[0])
        x0, x1 = max(cols[0] - grow, 0), min(cols[-1] + grow + 1, mask.shape[1])
        drawn = prev_faces[front_faces(camera, planes, sign)] if sign else prev_faces
        rendered = render_silhouette(crop_camera(camera, x0, y0, x1, y1), prev_vertices, drawn)
        if grow > 0:
            disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1))
            rendered = cv2.dilate(rendered.astype(np.uint8), disc).astype(bool)
        unexplained = mask[y0:y1, x0:x1] & ~rendered
        pixels, depth = camera.project(points)
        u = np.round(pixels[:, 0]).astype(np.int64) - x0
        v = np.round(pixels[:, 1]).astype(np.int64) - y0
        inside = (depth > 0) & (u >= 0) & (v >= 0) & (u < x1 - x0) & (v < y1 - y0)
        hit = np.zeros(len(points), dtype=bool)
        hit[inside] = unexplained[v[inside], u[inside]]
        support |= hit
    return support


def empty_targets() -> dict[str, np.ndarray]:
    """Targets of a frame without hull points (valid, zero rows)."""
    return {
        "points": np.zeros((0, 3), dtype=np.float32),
        "normals": np.zeros((0, 3), dtype=np.float32),
        "part": np.zeros(0, dtype=np.int32),
        "prob": np.zeros(0, dtype=np.float32),
        "group": np.zeros(0, dtype=np.int8),
        "keep": np.zeros(0, dtype=bool),
    }


def partition_frame(
    points: np.ndarray,
    normals: np.ndarray,
    prev_vertices: np.ndarray,
    prev_labels: np.ndarray,
    *,
    classifier: str = DEFAULTS["classifier"],
    bone: float = DEFAULTS["bone"],
    joint: float = DEFAULTS["joint"],
    keep_fraction: float = DEFAULTS["keep_fraction"],
    distance_factor: float | None = DEFAULTS["distance_factor"],
    mean_edge: float | None = None,
    motion: float | np.ndarray | None = None,
    neighbours: int = DEFAULTS["neighbours"],
    forest_trees: int = DEFAULTS["forest_trees"],
    frame: int = 0,
    seed: int = 0,
    supported: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Partition the hull points of one frame into parts and groups.

    Parameters
    ----------
    points : (n, 3) float, metres
        Hull vertices of frame ``frame``.
    normals : (n, 3) float
        Their unit outward normals.
    prev_vertices : (V, 3) float, metres
        Fit of the previous frame (the reference mesh at the first frame).
    prev_labels : (V,) int
        Part of each previous vertex (non-leaf joint index; -1 = leave out).
    classifier : str
        One of :data:`METHODS`.
    bone, joint : float
        Posterior thresholds of :func:`assign_groups`.
    keep_fraction : float
        Share of each part's on-bone points kept (:func:`subsample`).
    distance_factor : float or None
        Distance criterion (:func:`distance_outliers`) in mean edges; 0/None = off.
    mean_edge : float, metres, optional
        The model's mean edge length; estimated from ``prev_vertices`` when omitted
        (:func:`estimate_mean_edge`).
    motion : float or (V,) float, metres, optional
        Per-frame motion allowance of the distance criterion, e.g.
        ``observed_motion(fit[f-1], fit[f-2])``; None is 0.
    neighbours : int
        Voting neighbours of ``knn``.
    forest_trees : int
        Trees of ``random_forest``.
    frame : int
        Frame number (non-negative); with ``seed`` it fixes the subsampling.
    seed : int
        Seed (non-negative).
    supported : (n,) bool, optional
        Points that some view sees where the previous fit explains nothing
        (:func:`unexplained_support`): never distance outliers (a limb that moved far),
        unless they are more than :data:`SUPPORT_LIMIT` of the points.

    Returns
    -------
    dict
        ``points (n, 3) float32``, ``normals (n, 3) float32``, ``part (n,) int32`` (-1 for
        distance outliers), ``prob (n,) float32``, ``group (n,) int8``, ``keep (n,) bool``.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if normals.shape != points.shape:
        raise ValueError(f"normals {normals.shape} do not match points {points.shape}")
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(normals))):
        raise ValueError("hull points and normals must be finite")
    if int(frame) < 0 or int(seed) < 0:
        raise ValueError(f"frame and seed must be non-negative, got {frame} and {seed}")
    fitted = train_classifier(
        prev_vertices, prev_labels, classifier, seed, neighbours, forest_trees
    )
    if len(points) == 0:
        return empty_targets()
    part, prob = classify(points, fitted)
    group = assign_groups(prob, bone, joint)
    if distance_factor:
        edge = estimate_mean_edge(fitted.tree.data) if mean_edge is None else float(mean_edge)
        far, _ = distance_outliers(points, fitted, distance_factor, edge, motion)
        if supported is not None and np.mean(supported) <= SUPPORT_LIMIT:
            far &= ~np.asarray(supported, dtype=bool)
        group[far] = GROUP_OUTLIER
        part[far] = NO_PART
    rng = np.random.default_rng([int(seed), int(frame)])
    keep = subsample(group, part, keep_fraction, rng)
    return {
        "points": points.astype(np.float32),
        "normals": normals.astype(np.float32),
        "part": part.astype(np.int32),
        "prob": prob.astype(np.float32),
        "group": group,
        "keep": keep,
    }


def rejected_share(targets: dict[str, np.ndarray]) -> float:
    """Share of a frame's hull points rejected by the distance criterion (part -1): the
    hull the previous fit and the frame's motion do not explain. 0 for no points."""
    part = np.asarray(targets["part"])
    return float(np.mean(part == NO_PART)) if len(part) else 0.0


def check_targets(targets: dict[str, np.ndarray], where: str) -> dict[str, np.ndarray]:
    """Validate a targets dict and return it with canonical dtypes.

    Parameters
    ----------
    targets : dict
        Arrays named :data:`TARGET_KEYS`.
    where : str
        Named in error messages (the file).

    Returns
    -------
    dict

    Raises
    ------
    InputError
        A key is missing, or a shape, dtype or value is wrong.
    """
    missing = [k for k in TARGET_KEYS if k not in targets]
    if missing:
        raise InputError(f"{where}: missing array(s) {', '.join(missing)}")
    arrays = {k: np.asarray(targets[k]) for k in TARGET_KEYS}
    n = len(arrays["points"]) if arrays["points"].ndim else -1
    for key in TARGET_KEYS:
        shape = (n, 3) if key in ("points", "normals") else (n,)
        if arrays[key].shape != shape or n < 0:
            raise InputError(f"{where}: {key} must have shape {shape}, got {arrays[key].shape}")
    for key in ("points", "normals", "prob"):
        if not np.issubdtype(arrays[key].dtype, np.floating):
            raise InputError(f"{where}: {key} must be floating point, got {arrays[key].dtype}")
        if not np.all(np.isfinite(arrays[key])):
            raise InputError(f"{where}: {key} has non-finite values")
    for key in ("part", "group"):
        if not np.issubdtype(arrays[key].dtype, np.integer):
            raise InputError(f"{where}: {key} must be integers, got {arrays[key].dtype}")
    if arrays["keep"].dtype != bool:
        raise InputError(f"{where}: keep must be boolean, got {arrays['keep'].dtype}")
    if np.any((arrays["prob"] < 0) | (arrays["prob"] > 1)):
        raise InputError(f"{where}: prob must lie in [0, 1]")
    if not np.all(np.isin(arrays["part"], (NO_PART, *PART_JOINTS))):
        raise InputError(f"{where}: part must be a part joint {PART_JOINTS} or -1")
    if not np.all(np.isin(arrays["group"], (GROUP_BONE, GROUP_JOINT, GROUP_OUTLIER))):
        raise InputError(f"{where}: group must be 0, 1 or 2")
    if np.any(arrays["keep"] & (arrays["group"] == GROUP_OUTLIER)):
        raise InputError(f"{where}: an outlier (group 2) is marked keep")
    return {
        "points": arrays["points"].astype(np.float32),
        "normals": arrays["normals"].astype(np.float32),
        "part": arrays["part"].astype(np.int32),
        "prob": arrays["prob"].astype(np.float32),
        "group": arrays["group"].astype(np.int8),
        "keep": arrays["keep"],
    }


def save_targets(path: str | os.PathLike, targets: dict[str, np.ndarray]) -> None:
    """Write a frame's targets (``results/<ds>/targets/<frame>.npz``) atomically.

    Parameters
    ----------
    path : path-like
    targets : dict
        As returned by :func:`partition_frame`; validated first.
    """
    save_npz(path, check_targets(targets, str(path)))


def load_targets(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read and validate a targets file.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    dict
        :data:`TARGET_KEYS` with the dtypes of :func:`partition_frame`.

    Raises
    ------
    InputError
        Missing, unreadable or malformed file (the message names it).
    """
    path = Path(path)
    return check_targets(load_npz(path, required=TARGET_KEYS), str(path))
