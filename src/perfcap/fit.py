"""Fit files: ``fit/<frame>.npz`` (pose, patch transforms, diagnostics) and ``.ply``.

NPZ keys (float32 on disk, no pickle):

``vertices (V, 3)``
    The fitted surface, model topology (also in the PLY).
``tracked_vertices (V, 3)``, optional
    The tracker's own surface (its patches blended) when ``vertices`` is its refinement
    toward the silhouettes (``track.refine_iterations``); the next frame's partition
    starts from it. :func:`load_fit` gives ``vertices`` here when it is absent.
``joints (15, 3)``
    Joint positions, canonical order.
``patch_R (Np, 3, 3)``, ``patch_t (Np, 3)``
    Patch transforms: ``x_k(v) = R_k (v0 - c_k) + c_k + t_k``.
``energy_data``, ``energy_rigidity``, ``energy_bone``, ``energy_total``, ``sigma``
    Per EM iteration.
``iterations``, ``seconds``, ``frame``
    Scalars.
``status``, ``method``
    Strings: ``reference`` (the first frame: the model itself), ``ok``, ``retried``,
    ``no-targets`` or ``diverged``; the tracking method.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from perfcap.errors import InputError
from perfcap.io import load_npz, save_npz, write_mesh

FIT_KEYS = ("vertices", "joints", "patch_R", "patch_t", "status", "method", "frame")
ENERGY_KEYS = ("data", "rigidity", "bone", "total", "sigma")


def save_fit(
    npz_path: str | os.PathLike,
    ply_path: str | os.PathLike | None,
    *,
    vertices: np.ndarray,
    faces: np.ndarray,
    joints: np.ndarray,
    patch_R: np.ndarray,
    patch_t: np.ndarray,
    energy: dict[str, np.ndarray],
    iterations: int,
    status: str,
    method: str,
    frame: int,
    extra: dict[str, np.ndarray] | None = None,
) -> None:
    """Write one frame's fit (the PLY first, so a complete NPZ implies a complete PLY).

    No wall-clock time is stored (it goes to the logs and Snakemake's benchmark files):
    the same inputs give the same files, bit for bit.

    ``extra`` holds method-specific state, e.g. ``local_rotations (15, 3, 3)`` and
    ``root_translation (3,)`` of ``articulated_icp``, carried to the next frame.
    """
    if ply_path is not None:
        write_mesh(ply_path, vertices, faces)
    arrays = {
        "vertices": np.asarray(vertices, np.float32),
        "joints": np.asarray(joints, np.float32),
        "patch_R": np.asarray(patch_R, np.float32),
        "patch_t": np.asarray(patch_t, np.float32),
        "iterations": np.int64(iterations),
        "status": np.str_(status),
        "method": np.str_(method),
        "frame": np.int64(frame),
    }
    for key in ENERGY_KEYS:
        name = key if key == "sigma" else f"energy_{key}"
        arrays[name] = np.asarray(energy.get(key, []), np.float64)
    arrays.update(extra or {})
    save_npz(npz_path, arrays)


def load_fit(path: str | os.PathLike, n_vertices: int | None = None) -> dict[str, np.ndarray]:
    """Read a fit NPZ, checking its keys and shapes.

    Parameters
    ----------
    path : path-like
    n_vertices : int, optional
        Expected vertex count (the model's).

    Returns
    -------
    dict of str to ndarray (float64 for geometry)
    """
    path = Path(path)
    data = load_npz(path, required=FIT_KEYS)
    out = dict(data)
    for key in ("vertices", "joints", "patch_R", "patch_t"):
        out[key] = data[key].astype(np.float64)
    tracked = data.get("tracked_vertices")
    out["tracked_vertices"] = out["vertices"] if tracked is None else tracked.astype(np.float64)
    if out["joints"].shape != (15, 3):
        raise InputError(f"{path}: joints must have shape (15, 3), got {out['joints'].shape}")
    for key in ("vertices", "tracked_vertices"):
        expected = (n_vertices, 3) if n_vertices is not None else out["vertices"].shape
        if out[key].shape != expected:
            raise InputError(
                f"{path}: {key} must have shape ({expected[0]}, 3) like the "
                f"{'model' if n_vertices is not None else 'vertices'}, got {out[key].shape}"
            )
    Np = len(out["patch_t"])
    if out["patch_R"].shape != (Np, 3, 3) or out["patch_t"].shape != (Np, 3):
        raise InputError(f"{path}: patch_R and patch_t must have shapes (Np, 3, 3) and (Np, 3)")
    for key in ("vertices", "tracked_vertices", "joints", "patch_R", "patch_t"):
        if not np.all(np.isfinite(out[key])):
            raise InputError(f"{path}: {key} has non-finite values")
    out["status"] = str(data["status"])
    out["method"] = str(data["method"])
    out["frame"] = int(data["frame"])
    return out


def patch_transforms(
    reference: np.ndarray, vertices: np.ndarray, vertex_patch: np.ndarray, centres: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rigid transform of every patch that best maps its reference vertices to ``vertices``.

    Used to give fits made without patches (``articulated_icp``) the same file format:
    per patch, the least-squares rotation (Kabsch, batched SVD) about the patch centre.

    Parameters
    ----------
    reference : (V, 3) float, metres
    vertices : (V, 3) float, metres
    vertex_patch : (V,) int
    centres : (Np, 3) float, metres
        Reference patch centres ``c_k``.

    Returns
    -------
    R : (Np, 3, 3) float
    t : (Np, 3) float, metres
        With ``x_k(v) = R_k (v0 - c_k) + c_k + t_k``.
    """
    Np = len(centres)
    counts = np.bincount(vertex_patch, minlength=Np).astype(np.float64)[:, None]
    moved_centre = np.stack(
        [np.bincount(vertex_patch, vertices[:, j], minlength=Np) for j in range(3)], 1
    ) / np.maximum(counts, 1)
    a = reference - centres[vertex_patch]
    b = vertices - moved_centre[vertex_patch]
    outer = a[:, :, None] * b[:, None, :]
    cov = np.stack(
        [
            np.bincount(vertex_patch, outer[:, i, j], minlength=Np)
            for i in range(3)
            for j in range(3)
        ],
        1,
    ).reshape(Np, 3, 3)
    u, _, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(np.transpose(vt, (0, 2, 1)) @ np.transpose(u, (0, 2, 1))))
    fix = np.tile(np.eye(3), (Np, 1, 1))
    fix[:, 2, 2] = d
    R = np.transpose(vt, (0, 2, 1)) @ fix @ np.transpose(u, (0, 2, 1))
    return R, moved_centre - centres
