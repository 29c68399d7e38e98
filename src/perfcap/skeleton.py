"""The canonical 15-joint skeleton and its 10 rigid body parts.

Every stage speaks of joints and parts by their index in :data:`JOINT_NAMES`;
readers match a dataset's joints to this order by name.
"""

from __future__ import annotations

import numpy as np

JOINT_NAMES: tuple[str, ...] = (
    "pelvis",
    "neck",
    "head",
    "shoulder_l",
    "elbow_l",
    "wrist_l",
    "shoulder_r",
    "elbow_r",
    "wrist_r",
    "hip_l",
    "knee_l",
    "ankle_l",
    "hip_r",
    "knee_r",
    "ankle_r",
)
"""Joint names in canonical order; ``_l`` is the subject's left."""

N_JOINTS = len(JOINT_NAMES)

PARENTS: np.ndarray = np.array([-1, 0, 1, 1, 3, 4, 1, 6, 7, 0, 9, 10, 0, 12, 13], dtype=np.int64)
"""Parent joint index of each joint (-1 for the root, ``pelvis``)."""

CHILDREN: tuple[tuple[int, ...], ...] = tuple(
    tuple(int(c) for c in np.flatnonzero(j == PARENTS)) for j in range(N_JOINTS)
)
"""Child joint indices of each joint."""

LEAVES: tuple[int, ...] = tuple(j for j in range(N_JOINTS) if not CHILDREN[j])
"""Joints without children: head, wrists, ankles."""

PART_JOINTS: tuple[int, ...] = tuple(j for j in range(N_JOINTS) if CHILDREN[j])
"""The 10 non-leaf joints; a rigid part is named by its joint's index."""

PART_NAMES: dict[int, str] = {
    0: "torso",
    1: "head",
    3: "upper_arm_l",
    4: "forearm_l",
    6: "upper_arm_r",
    7: "forearm_r",
    9: "thigh_l",
    10: "shin_l",
    12: "thigh_r",
    13: "shin_r",
}
"""Human-readable name of each part, keyed by its joint index."""


def part_of_joint(joint: np.ndarray | int) -> np.ndarray:
    """Map joint indices to the part they belong to (a leaf counts for its parent).

    Parameters
    ----------
    joint : (n,) int or int
        Joint indices in canonical order.

    Returns
    -------
    part : (n,) int
        Index of the non-leaf joint naming each joint's part.
    """
    joint = np.asarray(joint, dtype=np.int64)
    leaf = np.isin(joint, LEAVES)
    return np.where(leaf, PARENTS[joint], joint)


def parts_from_weights(weights: np.ndarray) -> np.ndarray:
    """Part label per vertex: the non-leaf joint with the largest skinning weight.

    A leaf joint's weight is added to its parent's before the arg-max.

    Parameters
    ----------
    weights : (V, 15) float
        Skinning weights in canonical joint order.

    Returns
    -------
    labels : (V,) int
        Part of each vertex as a joint index (one of :data:`PART_JOINTS`).
    """
    weights = np.asarray(weights, dtype=np.float64)
    if weights.ndim != 2 or weights.shape[1] != N_JOINTS:
        raise ValueError(f"skinning weights must have shape (V, {N_JOINTS}), got {weights.shape}")
    folded = weights.copy()
    for leaf in LEAVES:
        folded[:, PARENTS[leaf]] += folded[:, leaf]
        folded[:, leaf] = -np.inf
    return np.argmax(folded, axis=1).astype(np.int64)
