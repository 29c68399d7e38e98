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

#: A fit with more than this fraction of its vertices outside some silhouette (by more
#: than :data:`LOST_EDGES` model edges) has lost the subject.
LOST_FRACTION = 0.2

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


def is_lost(status: str, hull_empty: bool, fields: Sequence, vertices, mean_edge: float) -> bool:
    """Whether a tracked frame has lost the subject.

    Lost: a fit that ``diverged``; ``no-targets`` while the hull is not empty (the
    subject is there, the partition found nothing of it near the last fit); or more
    than :data:`LOST_FRACTION` of the fit outside the silhouettes.
    """
    if status == "diverged":
        return True
    if status == "no-targets":
        return not hull_empty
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
        observe,
        register_pose,
    )

    start = time.perf_counter()
    options = options or RegisterOptions()
    obs = observe(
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

    Returns
    -------
    perfcap.track.FitResult
    """
    from perfcap.errors import InputError
    from perfcap.track import TrackState

    if not is_lost(result.status, hull.empty, fields, result.vertices, model.mean_edge):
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
