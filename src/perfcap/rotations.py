"""Small rotation helpers shared by the trackers, motion and export: cross-product
matrices, SO(3) exp/log, least-squares rotations (Kabsch)."""

from __future__ import annotations

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``[v]x`` of ``(..., 3)`` vectors, shape ``(..., 3, 3)``."""
    v = np.asarray(v, dtype=np.float64)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrices ``exp([w]x)`` of ``(n, 3)`` angle-axis vectors (Rodrigues)."""
    w = np.asarray(w, dtype=np.float64)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    K = skew(w)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Angle-axis vectors ``(n, 3)`` of rotation matrices ``(n, 3, 3)`` (inverse of exp_so3)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_rotvec()


def axial(M: np.ndarray) -> np.ndarray:
    """``sum d_k x d_l`` from ``M = sum d_k d_l^T``: the axial vector of ``M - M^T``."""
    return np.stack(
        [M[..., 1, 2] - M[..., 2, 1], M[..., 2, 0] - M[..., 0, 2], M[..., 0, 1] - M[..., 1, 0]],
        axis=-1,
    )


def kabsch(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Rotations best mapping vectors ``src`` onto ``dst`` in the least-squares sense.

    Parameters
    ----------
    src : (..., n, 3) float
        Vectors before (broadcast against ``dst``).
    dst : (..., n, 3) float
        Vectors after.
    weights : (n,) float, optional
        Weight of each vector pair (default 1).

    Returns
    -------
    (..., 3, 3) float
        Proper rotations R minimising ``sum_i w_i |R src_i - dst_i|^2``.
    """
    src, dst = np.broadcast_arrays(np.asarray(src, float), np.asarray(dst, float))
    w = np.ones(src.shape[-2]) if weights is None else np.asarray(weights, float)
    m = np.einsum("...ni,...nj,n->...ij", dst, src, w)
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    d = np.where(d == 0, 1.0, d)
    u = u * np.concatenate([np.ones((*d.shape, 2)), d[..., None]], axis=-1)[..., None, :]
    return u @ vt
