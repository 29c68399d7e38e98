"""The articulated body: forward kinematics and linear blend skinning.

Pose convention: every joint has a local rotation ``L_j`` relative to its parent,
expressed in the world-aligned rest frame (the rest pose has ``L_j = I`` for all
joints). Global rotations ``G_j = G_parent(j) @ L_j`` (``G_root = L_root``), joint
positions ``p_j = p_parent + G_parent @ (rest_j - rest_parent)`` and
``p_root = rest_root + root_translation``. A skinned vertex is
``v' = sum_j w_vj (G_j (v - rest_j) + p_j)``.

The built-in body (``assets/body.npz``, derived from CC0 MakeHuman data by
``scripts/build_body_asset.py``) is read with :func:`load_body` and posed with
:func:`pose_body`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from importlib.resources.abc import Traversable

import numpy as np

from perfcap.errors import InputError
from perfcap.skeleton import N_JOINTS, PARENTS

RESOLUTIONS: tuple[str, ...] = ("full", "track")
"""Mesh resolutions of the built-in body: the MakeHuman surface and its ~5000-vertex
decimation (a subset of the full vertices) used for tracking."""


def forward_kinematics(
    rest_joints: np.ndarray,
    local_rotations: np.ndarray,
    root_translation: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Pose the skeleton.

    Parameters
    ----------
    rest_joints : (15, 3) float, metres
        Rest-pose joint positions in canonical order.
    local_rotations : (..., 15, 3, 3) float
        Local joint rotations (see module docstring); leading axes are frames.
    root_translation : (..., 3) float, metres
        Root displacement from its rest position.

    Returns
    -------
    joints : (..., 15, 3) float, metres
        Posed joint positions.
    global_rotations : (..., 15, 3, 3) float
        Global joint rotations ``G_j``.
    """
    rest = np.asarray(rest_joints, dtype=np.float64)
    local = np.asarray(local_rotations, dtype=np.float64)
    lead = local.shape[:-3]
    root_t = np.broadcast_to(np.asarray(root_translation, dtype=np.float64), (*lead, 3))
    glob = np.empty_like(local)
    joints = np.empty((*lead, N_JOINTS, 3))
    # PARENTS lists every parent before its children, so one pass suffices.
    for j in range(N_JOINTS):
        p = PARENTS[j]
        if p < 0:
            glob[..., j, :, :] = local[..., j, :, :]
            joints[..., j, :] = rest[j] + root_t
        else:
            glob[..., j, :, :] = glob[..., p, :, :] @ local[..., j, :, :]
            joints[..., j, :] = joints[..., p, :] + glob[..., p, :, :] @ (rest[j] - rest[p])
    return joints, glob


def skin(
    vertices: np.ndarray,
    weights: np.ndarray,
    rest_joints: np.ndarray,
    joints: np.ndarray,
    global_rotations: np.ndarray,
) -> np.ndarray:
    """Linear blend skinning of rest-pose vertices to one pose.

    Parameters
    ----------
    vertices : (V, 3) float, metres
        Rest-pose vertices.
    weights : (V, 15) float
        Skinning weights, rows summing to 1.
    rest_joints : (15, 3) float, metres
        Rest-pose joints.
    joints : (15, 3) float, metres
        Posed joints, from :func:`forward_kinematics`.
    global_rotations : (15, 3, 3) float
        Global joint rotations, from :func:`forward_kinematics`.

    Returns
    -------
    (V, 3) float, metres
        Posed vertices.
    """
    G = np.asarray(global_rotations, dtype=np.float64)
    # Per-joint affine map x -> G_j x + (p_j - G_j rest_j), blended per vertex.
    offsets = np.asarray(joints, dtype=np.float64) - np.einsum("jab,jb->ja", G, rest_joints)
    A = np.concatenate([G.reshape(N_JOINTS, 9), offsets], axis=1)  # (15, 12)
    blended = np.asarray(weights, dtype=np.float64) @ A  # (V, 12)
    Gv = blended[:, :9].reshape(-1, 3, 3)
    return np.einsum("vab,vb->va", Gv, vertices) + blended[:, 9:]


@dataclass(frozen=True)
class Body:
    """A rest-pose body: surface mesh, skinning and skeleton.

    Attributes
    ----------
    vertices : (V, 3) float64, metres
        Rest-pose vertices (+Z up, feet on z = 0, pelvis at x = y = 0, facing -Y).
    faces : (F, 3) int64
        Triangles, oriented outward; the mesh is closed and one piece.
    weights : (V, 15) float64
        Skinning weights in canonical joint order, rows summing to 1.
    labels : (V,) int64
        Rigid part of each vertex, as the index of its non-leaf joint.
    joints : (15, 3) float64, metres
        Rest-pose joint positions in canonical order.
    build : str
        Body build name (see :func:`available_builds`).
    resolution : str
        ``"full"`` or ``"track"``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    labels: np.ndarray
    joints: np.ndarray
    build: str
    resolution: str


def _asset_file() -> Traversable:
    """The packaged asset, found relative to the installed module."""
    return resources.files("perfcap").joinpath("assets", "body.npz")


@lru_cache(maxsize=1)
def _asset() -> dict[str, np.ndarray]:
    """Arrays of ``body.npz``, read once per process (the file never changes at run time)."""
    with _asset_file().open("rb") as fh, np.load(fh, allow_pickle=False) as npz:
        arrays = {name: npz[name] for name in npz.files}
    for a in arrays.values():
        a.setflags(write=False)  # the cache is shared: callers get copies, never these
    return arrays


def available_builds() -> tuple[str, ...]:
    """Names of the built-in body builds, e.g. ``("average", "heavy", "slim")``."""
    return tuple(str(b) for b in _asset()["builds"])


def load_body(build: str = "average", resolution: str = "full") -> Body:
    """Load the built-in body.

    Parameters
    ----------
    build : str
        One of :func:`available_builds`. All builds share faces, weights and labels.
    resolution : str
        ``"full"`` (13380 vertices) or ``"track"`` (about 5000 of them, decimated).

    Returns
    -------
    Body
        Fresh float64/int64 arrays the caller may modify.

    Raises
    ------
    InputError
        Unknown build or resolution.
    """
    builds = available_builds()
    if build not in builds:
        raise InputError(f"unknown body build {build!r}; valid builds: {', '.join(builds)}")
    if resolution not in RESOLUTIONS:
        raise InputError(
            f"unknown body resolution {resolution!r}; valid resolutions: {', '.join(RESOLUTIONS)}"
        )
    a = _asset()
    vertices = a[f"vertices_{build}"].astype(np.float64)
    weights = a["weights"].astype(np.float64)
    labels = a["labels"].astype(np.int64)
    faces = a["faces"].astype(np.int64)
    if resolution == "track":
        # Decimated vertices are original vertices, so everything per vertex is a lookup.
        index = a["track_index"].astype(np.int64)
        vertices, weights, labels = vertices[index], weights[index], labels[index]
        faces = a["track_faces"].astype(np.int64)
    # Stored float32 rows sum to 1 only to ~1e-7; renormalise so that skinning with
    # identity rotations reproduces the rest pose to float64 rounding.
    weights /= weights.sum(axis=1, keepdims=True)
    return Body(
        vertices=vertices,
        faces=faces,
        weights=weights,
        labels=labels,
        joints=a[f"joints_{build}"].astype(np.float64),
        build=build,
        resolution=resolution,
    )


def pose_body(
    body: Body,
    local_rotations: np.ndarray,
    root_translation: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Pose a body by forward kinematics and linear blend skinning.

    Parameters
    ----------
    body : Body
        Rest-pose body, from :func:`load_body`.
    local_rotations : (15, 3, 3) float
        Local joint rotations (module docstring); identities give the rest pose.
    root_translation : (3,) float, metres
        Pelvis displacement from its rest position.

    Returns
    -------
    vertices : (V, 3) float64, metres
        Posed vertices (same order and faces as ``body``).
    joints : (15, 3) float64, metres
        Posed joints in canonical order.
    """
    local = np.asarray(local_rotations, dtype=np.float64)
    root_t = np.asarray(root_translation, dtype=np.float64)
    if local.shape != (N_JOINTS, 3, 3) or root_t.shape != (3,):
        raise ValueError(
            f"expected local_rotations (15, 3, 3) and root_translation (3,), "
            f"got {local.shape} and {root_t.shape}"
        )
    joints, glob = forward_kinematics(body.joints, local, root_t)
    vertices = skin(body.vertices, body.weights, body.joints, joints, glob)
    return vertices, joints
