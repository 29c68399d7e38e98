"""Accuracy metrics of a tracked sequence (DESIGN.md section 7)."""

from __future__ import annotations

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
    import trimesh

    mesh = trimesh.Trimesh(truth_vertices, truth_faces, process=False)
    _, distance, _ = trimesh.proximity.closest_point(mesh, np.asarray(vertices))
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
