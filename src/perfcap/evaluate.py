"""Accuracy metrics of a tracked sequence (docs/conventions.md, "Metrics")."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from perfcap.skeleton import PARENTS, PART_JOINTS

EVALUATED_JOINTS = np.arange(1, 15)
"""The 14 joints other than the pelvis (HumanEva-II style)."""


def joint_error(fitted: np.ndarray, truth: np.ndarray) -> float:
    """Mean Euclidean joint error over the 14 joints other than the pelvis.

    Parameters
    ----------
    fitted, truth : (15, 3) float, metres

    Returns
    -------
    float, metres
    """
    d = np.linalg.norm(np.asarray(fitted) - np.asarray(truth), axis=-1)
    return float(d[..., EVALUATED_JOINTS].mean())


def surface_error(
    vertices: np.ndarray, truth_vertices: np.ndarray, truth_faces: np.ndarray
) -> tuple[float, float]:
    """Distance from fitted vertices to the ground-truth surface (point to triangle).

    Parameters
    ----------
    vertices : (V, 3) float, metres
        Fitted vertices.
    truth_vertices : (W, 3) float, metres
    truth_faces : (G, 3) int

    Returns
    -------
    mean, p95 : float, metres
    """
    from perfcap.proximity import closest_points

    _, distance, _ = closest_points(vertices, truth_vertices, truth_faces)
    return float(distance.mean()), float(np.percentile(distance, 95))


def bone_lengths_by_part(joints: np.ndarray) -> dict[int, np.ndarray]:
    """Length of each part's bone over frames.

    For pelvis and neck (several children) the bone to the first child is used
    (pelvis-neck: the torso; neck-head: the head).

    Parameters
    ----------
    joints : (F, 15, 3) float, metres

    Returns
    -------
    dict of int to (F,) float, metres
        Keyed by part (its joint index).
    """
    joints = np.asarray(joints)
    out = {}
    for part in PART_JOINTS:
        child = int(np.flatnonzero(part == PARENTS)[0])
        out[part] = np.linalg.norm(joints[:, child] - joints[:, part], axis=-1)
    return out


PHANTOM_DISTANCE = 0.03
"""Hull points farther than this from the true surface are phantom volume (metres)."""

TRUE_SURFACE_DISTANCE = 0.01
"""Hull points within this distance of the true surface count as true surface (metres)."""


def partition_quality(
    points: np.ndarray,
    part: np.ndarray,
    group: np.ndarray,
    truth_vertices: np.ndarray,
    truth_faces: np.ndarray,
    truth_parts: np.ndarray,
) -> dict[str, float]:
    """Partition accuracy and outlier rejection against a ground-truth surface.

    Each hull point's true part is that of the nearest ground-truth surface point (the
    part of the nearest vertex of the closest triangle).

    Parameters
    ----------
    points : (n, 3) float, metres
        Hull points of one frame.
    part : (n,) int
        Predicted part (-1 for none).
    group : (n,) int
        0 on a bone, 1 near a joint, 2 outlier.
    truth_vertices : (W, 3) float, metres
    truth_faces : (G, 3) int
    truth_parts : (W,) int
        Part of each ground-truth vertex.

    Returns
    -------
    dict
        ``part_accuracy`` (points within 1 cm of the truth that are not outliers),
        ``phantom_fraction`` (points farther than 3 cm), ``phantom_recall`` (phantom points
        in the outlier group), ``true_dropped`` (points within 1 cm put in the outlier
        group); NaN where undefined.
    """
    from perfcap.proximity import closest_points

    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        nan = float("nan")
        return {
            "part_accuracy": nan,
            "phantom_fraction": nan,
            "phantom_recall": nan,
            "true_dropped": nan,
        }
    closest, distance, triangle = closest_points(points, truth_vertices, truth_faces)
    corners = np.asarray(truth_faces)[triangle]
    nearest = np.argmin(
        np.linalg.norm(np.asarray(truth_vertices)[corners] - closest[:, None, :], axis=2), axis=1
    )
    true_part = np.asarray(truth_parts)[corners[np.arange(len(points)), nearest]]
    near = distance <= TRUE_SURFACE_DISTANCE
    phantom = distance > PHANTOM_DISTANCE
    outlier = np.asarray(group) == 2
    labelled = near & ~outlier

    def ratio(a: np.ndarray, b: np.ndarray) -> float:
        return float(a.sum() / b.sum()) if b.any() else float("nan")

    return {
        "part_accuracy": ratio(labelled & (np.asarray(part) == true_part), labelled),
        "phantom_fraction": float(phantom.mean()),
        "phantom_recall": ratio(phantom & outlier, phantom),
        "true_dropped": ratio(near & outlier, near),
    }


def overlap_errors(
    cameras: Sequence, vertices: np.ndarray, faces: np.ndarray, observed: Sequence
) -> np.ndarray:
    """Silhouette overlap error of a fitted mesh in every view (docs/conventions.md, "Metrics").

    The mesh is rendered into each view with :func:`perfcap.render.render_silhouette`
    and compared with the observed silhouette by :func:`perfcap.render.overlap_error`:
    ``|rendered XOR observed| / |observed|``.

    Parameters
    ----------
    cameras : sequence of perfcap.cameras.Camera
    vertices : (V, 3) float, metres
        Fitted vertices.
    faces : (F, 3) int
    observed : sequence of (height, width) bool or None
        One silhouette per camera; None for a missing view.

    Returns
    -------
    (n_views,) float, percent
        ``nan`` for a missing view or an empty observed silhouette; the frame's error
        is ``np.nanmean`` of it.
    """
    from perfcap.render import overlap_error, render_silhouette

    out = np.full(len(cameras), np.nan)
    for i, (camera, mask) in enumerate(zip(cameras, observed, strict=True)):
        if mask is not None:
            out[i] = overlap_error(render_silhouette(camera, vertices, faces), mask)
    return out
