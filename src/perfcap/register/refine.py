"""Step 4 of the registration: the free-form refinement of the registered surface toward
the silhouettes."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from perfcap.articulated import (
    vertex_normals,
)
from perfcap.register.fit import _stack, silhouette_terms
from perfcap.register.subject import Observation

if TYPE_CHECKING:
    from perfcap.register import RegisterOptions


def uniform_laplacian(n_vertices: int, faces: np.ndarray):
    """Graph Laplacian ``I - D^-1 A`` of a mesh's edges, sparse ``(V, V)``."""
    import scipy.sparse as sp

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    A = ((A + A.T) > 0).astype(np.float64).tocsr()
    degree = np.asarray(A.sum(axis=1)).ravel()
    return sp.identity(n_vertices, format="csr") - sp.diags(1.0 / degree) @ A


def refine_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    obs: Observation,
    options: RegisterOptions,
) -> np.ndarray:
    """Free-form refinement of a posed mesh toward the silhouettes (step 4).

    Minimises, over a displacement ``d`` of every vertex, the two-sided silhouette
    residuals ``sum w (s + m . d_v)^2`` (re-linearised each pass) plus
    ``smoothness * sum_v |(L d)_v|^2 / e^2`` scaled by the data's mean weight, with ``L``
    the mesh's graph Laplacian, plus a small pull of ``d`` to zero (the data says
    nothing about tangential sliding).

    Parameters
    ----------
    vertices : (V, 3) float, metres
        Posed mesh after the pose and shape fit.
    faces : (F, 3) int
    obs : Observation
    options : RegisterOptions

    Returns
    -------
    (V, 3) float64, metres
        Refined vertices (same topology).
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    n = len(vertices)
    L = uniform_laplacian(n, faces)
    LtL = (L.T @ L).tocsr()
    x = np.asarray(vertices, dtype=np.float64).copy()
    for _ in range(options.refine_iterations):
        normals = vertex_normals(x, faces)
        res = _stack(silhouette_terms(obs, x, normals, faces, options))
        if len(res.vertex) == 0:
            break
        # Data blocks: sum w m m^T per vertex (3x3) and sum w s m.
        wmm = res.weight[:, None, None] * res.direction[:, :, None] * res.direction[:, None, :]
        blocks = np.zeros((n, 3, 3))
        np.add.at(blocks, res.vertex, wmm)
        rhs = np.zeros((n, 3))
        np.add.at(rhs, res.vertex, -(res.weight * res.offset)[:, None] * res.direction)
        scale = float(np.sum(blocks[:, [0, 1, 2], [0, 1, 2]]) / n)
        lam = options.smoothness * scale
        rows = (3 * np.arange(n)[:, None, None] + np.arange(3)[None, :, None]).repeat(3, 2)
        cols = (3 * np.arange(n)[:, None, None] + np.arange(3)[None, None, :]).repeat(3, 1)
        data = sp.csr_matrix((blocks.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * n, 3 * n))
        smooth = sp.kron(LtL, sp.identity(3), format="csr") * lam
        anchor = sp.identity(3 * n, format="csr") * (1e-3 * lam)
        d = spsolve((data + smooth + anchor).tocsc(), rhs.ravel()).reshape(n, 3)
        x = x + d
    return x
