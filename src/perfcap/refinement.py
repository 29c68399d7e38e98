"""Free-form refinement of a posed surface toward the observed silhouettes.

A skinned body takes a pose only as far as its skinning allows: loose clothes, hair, a
shoulder whose linear-blend skinning collapses when the arm is raised, or a registered
shape slightly off, all leave silhouette pixels unexplained or covered twice. This
module moves every vertex by a smooth displacement toward the two-sided contour
residuals of :func:`perfcap.silhouette.contour_terms` (rim vertices outside a silhouette
are pulled in, uncovered contour pulls the outline out), under a Laplacian smoothness
of the displacement: a few Gauss-Newton passes of a sparse linear least-squares problem.

It is the registration's last step (:func:`perfcap.register.register_frame`: the
registered surface becomes the subject's shape) and, per frame, the tracker's output
surface (``track.refine_iterations``): the patch transforms and joints are the tracker's,
the refined vertices only replace the surface written to the fit. Over several frames
of one skinned body (:func:`refine_over_frames`, the registration's ``refine_frames``)
one displacement is found for all of them, each frame moving it by its skinning.

The normal equations are symmetric positive definite (the data's 3x3 blocks, the
bi-Laplacian and a small pull of the displacement to zero), and solved by conjugate
gradients with a Jacobi preconditioner to a relative residual of :data:`CG_TOLERANCE`.
On a 5000-vertex body that is about 0.04 s a pass, against 0.4-1.2 s for a sparse LU
factorisation. What the looser tolerance leaves is in the smooth modes that only the
pull to zero holds, and the next pass re-linearises anyway: over 2 passes the surface
and overlap errors are those of a solve to 1e-6 (kick, 8 views: 0.89 mm and 0.93 %; the
crane with ``Camera1`` held out: 3.07 % and 7.68 % on ten frames), in 0.26 instead of
0.34-0.38 s a frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from perfcap.articulated import vertex_normals
from perfcap.silhouette import DistanceField, contour_terms

#: The displacement's pull to zero, relative to the smoothness weight: the data says
#: nothing about tangential sliding, which this keeps from drifting.
ANCHOR = 1e-3

#: Relative residual at which the conjugate gradients stop.
CG_TOLERANCE = 1e-3


def uniform_laplacian(n_vertices: int, faces: np.ndarray):
    """Graph Laplacian ``I - D^-1 A`` of a mesh's edges.

    Parameters
    ----------
    n_vertices : int
    faces : (F, 3) int

    Returns
    -------
    scipy.sparse.csr_matrix, (V, V)
    """
    import scipy.sparse as sp

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    A = ((A + A.T) > 0).astype(np.float64).tocsr()
    degree = np.maximum(np.asarray(A.sum(axis=1)).ravel(), 1.0)
    return sp.identity(n_vertices, format="csr") - sp.diags(1.0 / degree) @ A


def smoothness_matrix(n_vertices: int, faces: np.ndarray):
    """The refinement's smoothness ``L^T L`` on each coordinate of a displacement.

    It depends on the faces only: a tracker refining every frame of one model makes it
    once (:attr:`perfcap.track.PatchModel.smoothness`).

    Returns
    -------
    scipy.sparse.csr_matrix, (3V, 3V)
        Rows and columns ``3 v + k`` (vertex ``v``, coordinate ``k``).
    """
    import scipy.sparse as sp

    L = uniform_laplacian(n_vertices, faces)
    return sp.kron((L.T @ L).tocsr(), sp.identity(3), format="csr")


def silhouette_sizes(fields: Sequence[DistanceField]) -> np.ndarray:
    """Larger side of each silhouette's bounding box, ``(n_views,)`` float, pixels."""
    sizes = [
        float(np.max(np.ptp(f.contour, axis=0)) + 1.0) if len(f.contour) else 0.0 for f in fields
    ]
    return np.asarray(sizes)


def _block_matrix(blocks: np.ndarray):
    """Block-diagonal sparse matrix of ``(V, 3, 3)`` blocks, ``(3V, 3V)``."""
    import scipy.sparse as sp

    n = len(blocks)
    rows = (3 * np.arange(n)[:, None, None] + np.arange(3)[None, :, None]).repeat(3, 2)
    cols = (3 * np.arange(n)[:, None, None] + np.arange(3)[None, None, :]).repeat(3, 1)
    return sp.csr_matrix((blocks.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * n, 3 * n))


def refine_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    fields: Sequence[DistanceField],
    iterations: int,
    smoothness: float,
    silhouette_px: float = 2.0,
    gate: float = 0.15,
    tolerance: float = CG_TOLERANCE,
    sign: int = 0,
    smooth=None,
) -> np.ndarray:
    """A smooth displacement of every vertex toward the silhouettes.

    Minimises, over a displacement ``d`` of every vertex, the two-sided contour
    residuals ``sum w (s + m . d_v)^2`` (:func:`perfcap.silhouette.contour_terms`,
    re-linearised each pass) plus ``smoothness * sum_v |(L d)_v|^2`` scaled by the data's
    mean weight per vertex (so that the balance does not depend on the number of views
    or pixels), with ``L`` the mesh's graph Laplacian, plus :data:`ANCHOR` times that of
    ``|d|^2``. The one-frame case of :func:`refine_over_frames`.

    Parameters
    ----------
    vertices : (V, 3) float, metres
        Posed surface.
    faces : (F, 3) int
    fields : sequence of perfcap.silhouette.DistanceField
        The frame's silhouettes (each with its camera and outer contour).
    iterations : int
        Passes (0 returns the vertices unchanged).
    smoothness : float
        Weight of the displacement's Laplacian, relative to the data.
    silhouette_px : float
        Cauchy scale of the residuals, pixels.
    gate : float
        Largest distance from uncovered contour to the outline paired, as a fraction of
        the median silhouette size (:func:`silhouette_sizes`).
    tolerance : float
        Relative residual at which each pass's conjugate gradients stop.
    sign : int
        :func:`perfcap.hull.winding` of the mesh, when it is closed (0: unknown): the
        model is then rendered from the faces toward each camera only.
    smooth : scipy.sparse matrix, optional
        :func:`smoothness_matrix` of the faces, if already made.

    Returns
    -------
    (V, 3) float64, metres
        Refined vertices (same topology).
    """
    x = np.asarray(vertices, dtype=np.float64)
    args = (iterations, smoothness, silhouette_px, gate, tolerance, sign, smooth)
    # The frame's vertices as the passes moved them, not x + the summed steps: the same
    # arithmetic as a one-frame refinement always had.
    return refine_over_frames([x], [None], faces, [fields], *args)[1][0]


def refine_over_frames(
    vertices: Sequence[np.ndarray],
    blends: Sequence[np.ndarray | None],
    faces: np.ndarray,
    fields: Sequence[Sequence[DistanceField]],
    iterations: int,
    smoothness: float,
    silhouette_px: float = 2.0,
    gate: float = 0.15,
    tolerance: float = CG_TOLERANCE,
    sign: int = 0,
    smooth=None,
) -> tuple[np.ndarray, list[np.ndarray]]:
    """One smooth displacement of a skinned body toward several frames' silhouettes.

    The displacement ``d`` is in the body's reference coordinates (its rest pose, or
    one of the frames, whose matrices are then None); frame ``f`` moves vertex ``v`` by
    ``M_fv d_v``, where ``M_fv = B_fv B_rv^-1`` with ``B_fv`` the vertex's blended
    skinning matrix in frame ``f`` and ``B_rv`` the reference's (linear blend skinning
    is affine in the rest vertex, so this is exact).
    Each frame's contour residuals (:func:`perfcap.silhouette.contour_terms`) then pull
    ``d`` along ``M_fv^T m``, and one frame's noise, a blob or a rim the pose leaves
    slightly off, is outvoted by the others instead of becoming the shape. The energy,
    its smoothness and the solve are those of :func:`refine_surface`, with the data of
    all frames summed.

    Parameters
    ----------
    vertices : sequence of (V, 3) float, metres
        Each frame's posed surface.
    blends : sequence of (V, 3, 3) float or None
        Each frame's skinning matrices (None: the identity, the frame is the reference).
    faces : (F, 3) int
    fields : sequence of sequences of perfcap.silhouette.DistanceField
        Each frame's silhouettes.
    iterations, smoothness, silhouette_px, gate, tolerance, sign, smooth
        As :func:`refine_surface`; the gate is relative to each frame's own silhouettes.

    Returns
    -------
    displacement : (V, 3) float64, metres
        In reference coordinates (zero when there is no data).
    vertices : list of (V, 3) float64, metres
        Each frame's vertices moved by it (pass by pass).
    """
    if not len(vertices) or len(vertices) != len(blends) or len(vertices) != len(fields):
        raise ValueError("refine_over_frames: one blend and one set of fields per frame")
    import scipy.sparse as sp
    from scipy.sparse.linalg import LinearOperator, cg

    xs = [np.asarray(v, dtype=np.float64).copy() for v in vertices]
    n = len(xs[0])
    total = np.zeros((n, 3))
    if iterations <= 0 or not any(len(f) for f in fields):
        return total, xs
    if smooth is None:
        smooth = smoothness_matrix(n, faces)
    gates = [float(gate * np.median(silhouette_sizes(f))) if len(f) else 0.0 for f in fields]
    for _ in range(iterations):
        blocks = np.zeros((n, 3, 3))
        rhs = np.zeros((n, 3))
        for x, blend, views, gate_px in zip(xs, blends, fields, gates, strict=True):
            if not len(views):
                continue
            normals = vertex_normals(x, faces)
            parts = contour_terms(views, x, normals, faces, silhouette_px, gate_px, 1.0, sign)
            vertex, offset, direction, weight = (
                np.concatenate(c) for c in zip(*(p for _, p in parts), strict=True)
            )
            if blend is not None:
                # m . (M d) = (M^T m) . d
                direction = np.einsum("nab,na->nb", blend[vertex], direction)
            # Data blocks: sum w m m^T per vertex (3x3) and sum w s m.
            wmm = weight[:, None, None] * direction[:, :, None] * direction[:, None, :]
            np.add.at(blocks, vertex, wmm)
            np.add.at(rhs, vertex, -(weight * offset)[:, None] * direction)
        lam = smoothness * float(np.trace(blocks.sum(axis=0)) / n)
        if not lam > 0:
            break
        A = _block_matrix(blocks) + smooth * lam + sp.identity(3 * n, format="csr") * (ANCHOR * lam)
        diagonal = A.diagonal()
        jacobi = LinearOperator(A.shape, matvec=lambda v, dg=diagonal: v / dg, dtype=np.float64)
        step, _ = cg(A, rhs.ravel(), rtol=tolerance, maxiter=10 * n, M=jacobi)
        step = step.reshape(n, 3)
        total = total + step
        for i, blend in enumerate(blends):
            xs[i] = xs[i] + (step if blend is None else np.einsum("vab,vb->va", blend, step))
    return total, xs
