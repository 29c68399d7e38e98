"""Tracking: deform the reference mesh and move the skeleton to fit one frame's targets.

Methods (``TrackOptions.method``):

``huang2013`` (default)
    Huang, Boyer & Ilic (3DV 2013): EM over soft assignments of the kept targets to the
    patches of their body part (near-joint targets also to the adjacent parts), with an
    outlier class and a normal gate; the M-step is one Gauss-Newton step on 6 unknowns
    per patch (a small rotation applied on the left, ``R <- exp([w]x) R``, and a
    translation) and 3 per joint, minimising
    ``E = lambda_r E_r + lambda_d E_data + lambda_b E_bone``.
``cagniart2010``
    Cagniart, Boyer & Ilic (2010): the same patch tracker on all hull points, with no
    partition and no bone term; joints are read out afterwards by least squares from
    the patch transforms through the bone binding.
``articulated_icp``
    Skeleton only (see :mod:`perfcap.articulated`).

Each energy term is a weighted *mean* of squared residuals (divided by the sum of its
weights), so the lambdas keep their meaning whatever the mesh resolution, the number
of patches or the number of targets. Residuals are in metres.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from perfcap.errors import InputError
from perfcap.skeleton import N_JOINTS, PART_JOINTS

METHODS = ("huang2013", "cagniart2010", "articulated_icp")
STATUSES = ("ok", "no-targets", "diverged", "retried")


@dataclass(frozen=True)
class TrackOptions:
    """Parameters of the tracker (see config/README.md, section ``track``).

    Attributes
    ----------
    method : str
        One of :data:`METHODS`.
    lambda_d, lambda_r, lambda_b : float
        Weights of the data, rigidity and bone-binding terms (the paper's 10, 1, 1).
    max_iterations : int
        EM iterations per frame.
    convergence : float
        Stop when no patch centre moves more than this fraction of the mean edge.
    sigma_init : float
        Initial sigma of the E-step, in mean edges.
    sigma_min : float
        Floor of sigma, in mean edges (targets are only as precise as the hull).
    outlier_weight : float
        Constant weight of the outlier class against ``exp(-d^2 / 2 sigma^2)``.
    normal_gate : float
        Minimum dot product between a target's normal and a candidate's.
    min_weight : float
        Assignments with a smaller posterior are dropped from the M-step.
    neighbours : int
        Nearest predicted vertices examined per target in the E-step.
    damping : float
        Levenberg-Marquardt damping, relative to the diagonal of the normal matrix.
    bone_jump : float
        A relative change of any bone length beyond this flags the frame as diverged.
    retry : bool
        Retry a diverged frame from the previous fit with conservative settings.
    """

    method: str = "huang2013"
    lambda_d: float = 10.0
    lambda_r: float = 1.0
    lambda_b: float = 1.0
    max_iterations: int = 30
    convergence: float = 0.07
    sigma_init: float = 4.0
    sigma_min: float = 0.5
    outlier_weight: float = 0.01
    normal_gate: float = 0.5
    min_weight: float = 1e-4
    neighbours: int = 32
    damping: float = 1e-3
    bone_jump: float = 0.2
    retry: bool = True
    stiffness_start: float = 1.0
    stiffness_decay: float = 0.5
    sigma_decay: float = 0.0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(
                f"track.method: unknown method {self.method!r} (expected {', '.join(METHODS)})"
            )
        for name in ("lambda_d", "lambda_r", "lambda_b", "outlier_weight", "damping"):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise InputError(f"track.{name}: must be finite and >= 0")
        if self.max_iterations < 1:
            raise InputError("track.max_iterations: must be at least 1")


@dataclass
class TrackState:
    """Per-frame unknowns.

    Attributes
    ----------
    R : (Np, 3, 3) float
        Patch rotations (reference to current).
    t : (Np, 3) float, metres
        Patch translations.
    joints : (15, 3) float, metres
        Joint positions.
    """

    R: np.ndarray
    t: np.ndarray
    joints: np.ndarray

    def copy(self) -> TrackState:
        return TrackState(self.R.copy(), self.t.copy(), self.joints.copy())


@dataclass
class FitResult:
    """Outcome of tracking one frame.

    Attributes
    ----------
    state : TrackState
    vertices : (V, 3) float, metres
        Blended output surface (model topology).
    energy : dict of str to (iterations,) float
        ``data``, ``rigidity``, ``bone``, ``total`` and ``sigma`` per iteration.
    iterations : int
    seconds : float
    status : str
        ``ok``, ``no-targets``, ``diverged`` or ``retried`` (diverged, then recovered).
    timings : dict of str to float
        Seconds in the E-step, assembly and solve.
    """

    state: TrackState
    vertices: np.ndarray
    energy: dict[str, np.ndarray]
    iterations: int
    seconds: float
    status: str
    timings: dict[str, float] = field(default_factory=dict)


# --- small rotation helpers -----------------------------------------------------------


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


def axial(M: np.ndarray) -> np.ndarray:
    """``sum d_k x d_l`` from ``M = sum d_k d_l^T``: the axial vector of ``M - M^T``."""
    return np.stack(
        [M[..., 1, 2] - M[..., 2, 1], M[..., 2, 0] - M[..., 0, 2], M[..., 0, 1] - M[..., 1, 0]],
        axis=-1,
    )


# --- the patch model seen by the tracker ----------------------------------------------


@dataclass(frozen=True)
class PatchModel:
    """What the tracker needs of the prepared model, with per-frame constants.

    Attributes
    ----------
    vertices : (V, 3) float, metres
        Reference vertices ``v0``.
    normals : (V, 3) float
        Reference vertex normals (outward, unit).
    patch : (V,) int
        Patch of each vertex.
    centres : (Np, 3) float, metres
        Patch centres ``c_k``.
    patch_part : (Np,) int
        Body part (non-leaf joint index) of each patch.
    blend_rows, blend_cols, blend_vals : (nnz,) int, int, float
        Blend weights of vertex ``rows`` on patch ``cols``.
    pairs : (P, 2) int
        Neighbouring patch pairs ``k < l``.
    pair_moments : dict of str to array
        Per-pair rigidity moments (see :func:`rigidity_moments`).
    bone_a, bone_b : (Np,) int
        Joint and bone child of each patch.
    gamma, kappa : (Np,) float
        Bone binding: position along the bone and weight.
    beta0 : (Np, 3) float, metres
        Offset from the patch centre to its foot on the bone, reference pose.
    part_adjacency : (15, 15) bool
        Parts that touch (indexed by joint).
    mean_edge : float, metres
    """

    vertices: np.ndarray
    normals: np.ndarray
    patch: np.ndarray
    centres: np.ndarray
    patch_part: np.ndarray
    blend_rows: np.ndarray
    blend_cols: np.ndarray
    blend_vals: np.ndarray
    pairs: np.ndarray
    pair_moments: dict
    bone_a: np.ndarray
    bone_b: np.ndarray
    gamma: np.ndarray
    kappa: np.ndarray
    beta0: np.ndarray
    part_adjacency: np.ndarray
    mean_edge: float

    @property
    def n_patches(self) -> int:
        return len(self.centres)


def rigidity_moments(
    vertices: np.ndarray,
    centres: np.ndarray,
    patch: np.ndarray,
    pairs: np.ndarray,
    blend_rows: np.ndarray,
    blend_cols: np.ndarray,
    blend_vals: np.ndarray,
) -> dict[str, np.ndarray]:
    """Per-pair sums that make the rigidity term independent of the vertex count.

    For a pair (k, l) and each vertex v of ``P_k u P_l`` with weight
    ``w = alpha_vk + alpha_vl`` (the blend weights) and reference offsets
    ``e_k = v0 - c_k``, ``e_l = v0 - c_l``: ``W = sum w``, ``Sk = sum w e_k``,
    ``Sl = sum w e_l``, ``Mkk = sum w e_k e_k^T``, ``Mll``, ``Mkl = sum w e_k e_l^T``.
    With the current rotations these give every block of the normal equations
    (ALGORITHM.md, Rigidity); they depend only on the reference, so they are
    computed once.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    centres : (Np, 3) float, metres
    patch : (V,) int
    pairs : (P, 2) int
    blend_rows, blend_cols, blend_vals : (nnz,) int, int, float
        Sparse blend weights ``alpha[rows, cols] = vals``.

    Returns
    -------
    dict of str to array
        ``W (P,)``, ``Sk, Sl (P, 3)``, ``Mkk, Mll, Mkl (P, 3, 3)``.
    """
    import scipy.sparse as sp

    V, Np, P = len(vertices), len(centres), len(pairs)
    alpha = sp.csr_matrix((blend_vals, (blend_rows, blend_cols)), shape=(V, Np))
    order = np.argsort(patch, kind="stable")
    counts = np.bincount(patch, minlength=Np)
    starts = np.concatenate([[0], np.cumsum(counts)])
    pair_idx, vert_idx = [], []
    for side in (0, 1):
        owner = pairs[:, side]
        n = counts[owner]
        pair_idx.append(np.repeat(np.arange(P), n))
        within = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        vert_idx.append(order[np.repeat(starts[owner], n) + within])
    sample_pair = np.concatenate(pair_idx)
    sample_vert = np.concatenate(vert_idx)
    k, l_ = pairs[sample_pair, 0], pairs[sample_pair, 1]
    w = np.asarray(alpha[sample_vert, k]).ravel() + np.asarray(alpha[sample_vert, l_]).ravel()
    ek = vertices[sample_vert] - centres[k]
    el = vertices[sample_vert] - centres[l_]

    def per_pair(values: np.ndarray) -> np.ndarray:
        flat = values.reshape(len(values), -1)
        out = np.stack(
            [np.bincount(sample_pair, flat[:, j], minlength=P) for j in range(flat.shape[1])],
            axis=1,
        )
        return out.reshape((P, *values.shape[1:]))

    return {
        "W": per_pair(w),
        "Sk": per_pair(w[:, None] * ek),
        "Sl": per_pair(w[:, None] * el),
        "Mkk": per_pair(w[:, None, None] * ek[:, :, None] * ek[:, None, :]),
        "Mll": per_pair(w[:, None, None] * el[:, :, None] * el[:, None, :]),
        "Mkl": per_pair(w[:, None, None] * ek[:, :, None] * el[:, None, :]),
    }


def patch_model(model) -> PatchModel:
    """The tracker's view of a prepared :class:`perfcap.model.TrackingModel`.

    Computes what stays constant over a sequence: reference normals, neighbour pairs
    and their rigidity moments.

    Parameters
    ----------
    model : perfcap.model.TrackingModel

    Returns
    -------
    PatchModel
    """
    from perfcap.hull import vertex_normals

    adjacency = model.patch_adjacency.tocoo()
    upper = adjacency.row < adjacency.col
    pairs = np.column_stack([adjacency.row[upper], adjacency.col[upper]]).astype(np.int64)
    blend = model.blend_weights.tocoo()
    rows, cols, vals = blend.row.astype(np.int64), blend.col.astype(np.int64), blend.data
    patch = np.asarray(model.vertex_patch, dtype=np.int64)
    moments = rigidity_moments(model.vertices, model.patch_centres, patch, pairs, rows, cols, vals)
    # The model's 10x10 part adjacency, re-indexed by joint for direct lookups.
    parts = np.asarray(PART_JOINTS)
    adjacency15 = np.zeros((N_JOINTS, N_JOINTS), dtype=bool)
    adjacency15[np.ix_(parts, parts)] = model.part_adjacency
    return PatchModel(
        vertices=np.asarray(model.vertices, dtype=np.float64),
        normals=vertex_normals(model.vertices, model.faces),
        patch=patch,
        centres=np.asarray(model.patch_centres, dtype=np.float64),
        patch_part=np.asarray(model.patch_joint, dtype=np.int64),
        blend_rows=rows,
        blend_cols=cols,
        blend_vals=vals,
        pairs=pairs,
        pair_moments=moments,
        bone_a=np.asarray(model.patch_joint, dtype=np.int64),
        bone_b=np.asarray(model.patch_child, dtype=np.int64),
        gamma=np.asarray(model.gamma, dtype=np.float64),
        kappa=np.asarray(model.kappa, dtype=np.float64),
        beta0=np.asarray(model.beta0, dtype=np.float64),
        part_adjacency=adjacency15,
        mean_edge=float(model.mean_edge),
    )


def rest_state(pm: PatchModel, joints: np.ndarray) -> TrackState:
    """The reference pose: identity rotations, zero translations, the model's joints."""
    Np = pm.n_patches
    return TrackState(np.tile(np.eye(3), (Np, 1, 1)), np.zeros((Np, 3)), joints.copy())


# --- targets ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Targets:
    """The points one frame is fitted to.

    Attributes
    ----------
    points : (n, 3) float, metres
    normals : (n, 3) float
        Outward unit normals.
    part : (n,) int
        Part (non-leaf joint index) of each target, -1 for "any patch".
    near_joint : (n,) bool
        Near-joint targets may also match the parts adjacent to their own.
    """

    points: np.ndarray
    normals: np.ndarray
    part: np.ndarray
    near_joint: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def unrestricted_targets(points: np.ndarray, normals: np.ndarray) -> Targets:
    """Targets that may match any patch (no partition), e.g. raw hull vertices."""
    n = len(points)
    return Targets(
        np.asarray(points, np.float64).reshape(-1, 3),
        np.asarray(normals, np.float64).reshape(-1, 3),
        np.full(n, -1, dtype=np.int64),
        np.zeros(n, dtype=bool),
    )


# --- predictions -------------------------------------------------------------------------


def patch_predictions(
    pm: PatchModel, state: TrackState, vertex: np.ndarray, patch: np.ndarray
) -> np.ndarray:
    """Where patch ``patch[i]`` puts reference vertex ``vertex[i]``.

    Parameters
    ----------
    pm : PatchModel
    state : TrackState
    vertex, patch : (n,) int

    Returns
    -------
    (n, 3) float, metres
        ``R_k (v0 - c_k) + c_k + t_k``.
    """
    c = pm.centres[patch]
    d = np.einsum("nab,nb->na", state.R[patch], pm.vertices[vertex] - c)
    return d + c + state.t[patch]


def own_predictions(pm: PatchModel, state: TrackState) -> tuple[np.ndarray, np.ndarray]:
    """Every vertex as predicted by its own patch, with its predicted normal.

    Returns
    -------
    positions : (V, 3) float, metres
    normals : (V, 3) float
    """
    V = len(pm.vertices)
    positions = patch_predictions(pm, state, np.arange(V), pm.patch)
    normals = np.einsum("nab,nb->na", state.R[pm.patch], pm.normals)
    return positions, normals


def blend_vertices(pm: PatchModel, state: TrackState) -> np.ndarray:
    """The output surface: each vertex blends its patch's and the neighbours' predictions.

    Returns
    -------
    (V, 3) float, metres
    """
    pred = patch_predictions(pm, state, pm.blend_rows, pm.blend_cols)
    weighted = pred * pm.blend_vals[:, None]
    V = len(pm.vertices)
    return np.stack([np.bincount(pm.blend_rows, weighted[:, j], minlength=V) for j in range(3)], 1)


# --- E-step ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Assignments:
    """Soft target-to-patch assignments of one EM iteration.

    Attributes
    ----------
    target, patch, vertex : (m,) int
        Target i, patch k, and v_ik, the vertex of P_k nearest to target i.
    weight : (m,) float
        Posterior ``c_ik``.
    """

    target: np.ndarray
    patch: np.ndarray
    vertex: np.ndarray
    weight: np.ndarray

    def __len__(self) -> int:
        return len(self.target)


def allowed_parts(part_adjacency: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tables ``(15, 15)`` of the patch parts a target of part p may match.

    Returns
    -------
    own : (15, 15) bool
        On-bone targets: their own part only.
    near : (15, 15) bool
        Near-joint targets: their part and the adjacent ones.
    """
    own = np.eye(N_JOINTS, dtype=bool)
    return own, own | part_adjacency


def e_step(
    pm: PatchModel, state: TrackState, targets: Targets, sigma: float, opts: TrackOptions
) -> Assignments:
    """Soft assignments of targets to patches (Cagniart et al. 2010, with the partition).

    For target i and patch k, v_ik is the vertex of P_k nearest to y_i among those
    whose predicted normal agrees with y_i's (dot > ``normal_gate``), searched among
    the ``neighbours`` nearest predicted vertices within 3 sigma (a k-d tree over the
    current predictions). ``c_ik = w_ik / (sum_l w_il + outlier_weight)`` with
    ``w_ik = exp(-d_ik^2 / 2 sigma^2)``.

    Parameters
    ----------
    pm : PatchModel
    state : TrackState
    targets : Targets
    sigma : float, metres
    opts : TrackOptions

    Returns
    -------
    Assignments
    """
    positions, normals = own_predictions(pm, state)
    V = len(positions)
    k = min(opts.neighbours, V)
    dist, idx = cKDTree(positions).query(targets.points, k=k, distance_upper_bound=3.0 * sigma)
    dist, idx = dist.reshape(len(targets), k), idx.reshape(len(targets), k)
    rows = np.repeat(np.arange(len(targets)), k)
    dist, idx = dist.ravel(), idx.ravel()
    ok = idx < V
    rows, dist, idx = rows[ok], dist[ok], idx[ok]
    ok = np.einsum("ij,ij->i", normals[idx], targets.normals[rows]) > opts.normal_gate
    tpart = targets.part[rows]
    ppart = pm.patch_part[pm.patch[idx]]
    own, near = allowed_parts(pm.part_adjacency)
    table = np.where(targets.near_joint[rows], near[tpart, ppart], own[tpart, ppart])
    ok &= (tpart < 0) | table
    rows, dist, idx = rows[ok], dist[ok], idx[ok]
    patch = pm.patch[idx]
    # Neighbours come sorted by distance, so the first hit of each (target, patch) is v_ik.
    _, first = np.unique(rows * pm.n_patches + patch, return_index=True)
    rows, dist, idx, patch = rows[first], dist[first], idx[first], patch[first]
    w = np.exp(-0.5 * (dist / sigma) ** 2)
    total = np.bincount(rows, w, minlength=len(targets)) + opts.outlier_weight
    c = w / total[rows]
    keep = c > opts.min_weight
    return Assignments(rows[keep], patch[keep], idx[keep], c[keep])


# --- M-step: normal equations ------------------------------------------------------------


class BlockAssembler:
    """Collects dense blocks of a sparse symmetric matrix, summed when converted.

    Per-iteration dense ``(n, n)`` buffers cost more in page faults than the whole
    solve on this kind of machine, so blocks go straight into COO triplets.
    """

    def __init__(self, n: int) -> None:
        self.n = n
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []

    def add(self, row0: np.ndarray, col0: np.ndarray, blocks: np.ndarray) -> None:
        """Add ``(m, a, b)`` blocks whose top-left corners are at ``(row0[i], col0[i])``."""
        m, a, b = blocks.shape
        r = row0[:, None, None] + np.arange(a)[None, :, None]
        c = col0[:, None, None] + np.arange(b)[None, None, :]
        self.rows.append(np.broadcast_to(r, blocks.shape).ravel())
        self.cols.append(np.broadcast_to(c, blocks.shape).ravel())
        self.vals.append(np.ascontiguousarray(blocks).ravel())

    def add_symmetric(self, row0: np.ndarray, col0: np.ndarray, blocks: np.ndarray) -> None:
        """Add off-diagonal blocks and their transposes."""
        self.add(row0, col0, blocks)
        self.add(col0, row0, np.transpose(blocks, (0, 2, 1)))

    def matrix(self):
        """The summed matrix as ``scipy.sparse.csc_matrix``."""
        import scipy.sparse as sp

        if not self.vals:
            return sp.csc_matrix((self.n, self.n))
        return sp.coo_matrix(
            (np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
            shape=(self.n, self.n),
        ).tocsc()


def _add_vector(g: np.ndarray, rows: np.ndarray, values: np.ndarray) -> None:
    np.add.at(g, rows[:, None] + np.arange(values.shape[1])[None, :], values)


def _trace_eye(D: np.ndarray) -> np.ndarray:
    """``tr(D) I`` for a stack of 3x3 matrices."""
    return np.trace(D, axis1=1, axis2=2)[:, None, None] * np.eye(3)


def _patch_block(lin_rot: np.ndarray, rot_rot: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """6x6 blocks ``[[rot_rot, lin_rot], [lin_rot^T, weight I]]`` of one patch."""
    m = len(weight)
    out = np.zeros((m, 6, 6))
    out[:, :3, :3] = rot_rot
    out[:, :3, 3:] = lin_rot
    out[:, 3:, :3] = np.transpose(lin_rot, (0, 2, 1))
    out[:, 3:, 3:] = weight[:, None, None] * np.eye(3)
    return out


def normal_equations(
    pm: PatchModel,
    state: TrackState,
    targets: Targets,
    assign: Assignments,
    opts: TrackOptions,
    bone_term: bool,
) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """Gauss-Newton normal equations ``H delta = -g`` of the linearised energy.

    Unknowns: per patch ``[w (3), dt (3)]`` (patch k at ``6k``), then the 15 joints
    (``6 Np + 3 j``). Each term is a weighted mean (see the module docstring).

    Returns
    -------
    H : (n, n) float
    g : (n,) float
        Gradient ``J^T W r``.
    energy : dict of str to float
        Unweighted means ``data``, ``rigidity``, ``bone`` and the weighted ``total``.
    """
    Np = pm.n_patches
    n = 6 * Np + 3 * N_JOINTS
    H = BlockAssembler(n)
    g = np.zeros(n)
    energy = {"data": 0.0, "rigidity": 0.0, "bone": 0.0}
    I3 = np.eye(3)

    # Rigidity, from the per-pair moments.
    mo = pm.pair_moments
    k, l_ = pm.pairs[:, 0], pm.pairs[:, 1]
    if len(k) and opts.lambda_r > 0:
        Rk, Rl = state.R[k], state.R[l_]
        ak = np.einsum("pab,pb->pa", Rk, mo["Sk"])
        al = np.einsum("pab,pb->pa", Rl, mo["Sl"])
        Dkk = Rk @ mo["Mkk"] @ np.transpose(Rk, (0, 2, 1))
        Dll = Rl @ mo["Mll"] @ np.transpose(Rl, (0, 2, 1))
        Dkl = Rk @ mo["Mkl"] @ np.transpose(Rl, (0, 2, 1))
        W = mo["W"]
        delta = (pm.centres[k] + state.t[k]) - (pm.centres[l_] + state.t[l_])
        tr = np.trace
        e_pairs = (
            tr(Dkk, axis1=1, axis2=2)
            + tr(Dll, axis1=1, axis2=2)
            + W * np.einsum("pa,pa->p", delta, delta)
            - 2 * tr(Dkl, axis1=1, axis2=2)
            + 2 * np.einsum("pa,pa->p", ak - al, delta)
        )
        scale = opts.lambda_r / W.sum()
        energy["rigidity"] = float(e_pairs.sum() / W.sum())
        Hkk = _patch_block(skew(ak), _trace_eye(Dkk) - Dkk, W)
        Hll = _patch_block(skew(al), _trace_eye(Dll) - Dll, W)
        # Cross block J_k^T J_l (see ALGORITHM.md): rot-rot -(tr(Dkl) I - Dkl^T).
        Hkl = np.zeros((len(k), 6, 6))
        Hkl[:, :3, :3] = -(_trace_eye(Dkl) - np.transpose(Dkl, (0, 2, 1)))
        Hkl[:, :3, 3:] = -skew(ak)
        Hkl[:, 3:, :3] = skew(al)
        Hkl[:, 3:, 3:] = -W[:, None, None] * I3
        H.add(6 * k, 6 * k, scale * Hkk)
        H.add(6 * l_, 6 * l_, scale * Hll)
        H.add_symmetric(6 * k, 6 * l_, scale * Hkl)
        cross = axial(Dkl)
        sum_r = ak - al + W[:, None] * delta
        gk = np.concatenate([-cross + np.cross(ak, delta), sum_r], axis=1)
        gl = -np.concatenate([-cross + np.cross(al, delta), sum_r], axis=1)
        _add_vector(g, 6 * k, scale * gk)
        _add_vector(g, 6 * l_, scale * gl)

    # Data term.
    if len(assign) and opts.lambda_d > 0:
        p = assign.patch
        c = assign.weight
        x = patch_predictions(pm, state, assign.vertex, p)
        d = x - pm.centres[p] - state.t[p]
        r = x - targets.points[assign.target]
        scale = opts.lambda_d / c.sum()
        energy["data"] = float(np.sum(c * np.einsum("ia,ia->i", r, r)) / c.sum())
        dd = np.einsum("ia,ib->iab", d, d)
        blocks = _patch_block(
            c[:, None, None] * skew(d),
            c[:, None, None] * (np.einsum("ia,ia->i", d, d)[:, None, None] * I3 - dd),
            c,
        )
        # Sum per patch before assembly: thousands of pairs share a few hundred blocks.
        flat = blocks.reshape(len(p), 36)
        per_patch = np.stack([np.bincount(p, flat[:, j], minlength=Np) for j in range(36)], 1)
        H.add(6 * np.arange(Np), 6 * np.arange(Np), scale * per_patch.reshape(Np, 6, 6))
        grad = np.concatenate([np.cross(d, r), r], axis=1) * c[:, None]
        for j in range(6):
            g[j : 6 * Np : 6] += scale * np.bincount(p, grad[:, j], minlength=Np)

    # Bone binding.
    if bone_term and opts.lambda_b > 0:
        kap = pm.kappa
        b = np.einsum("kab,kb->ka", state.R, pm.beta0)
        ja, jb = pm.bone_a, pm.bone_b
        gam = pm.gamma
        r = (
            b
            + pm.centres
            + state.t
            - gam[:, None] * state.joints[ja]
            - (1 - gam)[:, None] * state.joints[jb]
        )
        scale = opts.lambda_b / kap.sum()
        energy["bone"] = float(np.sum(kap * np.einsum("ka,ka->k", r, r)) / kap.sum())
        # J = [A | I | -gamma I | -(1 - gamma) I] with A = -[b]x.
        A = -skew(b)
        Jp = np.concatenate([A, np.broadcast_to(I3, A.shape)], axis=2)  # (Np, 3, 6)
        kp = np.arange(Np)
        w = scale * kap
        JpT = np.transpose(Jp, (0, 2, 1))
        H.add(6 * kp, 6 * kp, w[:, None, None] * (JpT @ Jp))
        coef = {"a": -gam, "b": -(1 - gam)}
        joint_of = {"a": ja, "b": jb}
        for s1 in ("a", "b"):
            col = 6 * Np + 3 * joint_of[s1]
            blk = w[:, None, None] * JpT * coef[s1][:, None, None]  # (Np, 6, 3)
            H.add_symmetric(6 * kp, col, blk)
            for s2 in ("a", "b"):
                col2 = 6 * Np + 3 * joint_of[s2]
                jj = (w * coef[s1] * coef[s2])[:, None, None] * I3
                H.add(col, col2, np.broadcast_to(jj, (Np, 3, 3)))
            _add_vector(g, col, (w * coef[s1])[:, None] * r)
        _add_vector(g, 6 * kp, w[:, None] * np.einsum("kia,ki->ka", Jp, r))

    energy["total"] = (
        opts.lambda_d * energy["data"]
        + opts.lambda_r * energy["rigidity"]
        + (opts.lambda_b * energy["bone"] if bone_term else 0.0)
    )
    return H.matrix(), g, energy


def solve_step(H, g: np.ndarray, damping: float) -> np.ndarray:
    """Solve the damped normal equations ``(H + mu diag(H) + eps I) delta = -g``.

    ``H`` is sparse (the patch adjacency pattern plus the joint blocks); a sparse LU
    with a fill-reducing ordering is much cheaper here than a dense Cholesky, whose
    ``(n, n)`` buffers dominate at a few hundred patches.

    Parameters
    ----------
    H : (n, n) scipy.sparse matrix
        Symmetric positive semi-definite normal matrix.
    g : (n,) float
        Gradient.
    damping : float
        Levenberg-Marquardt factor on the diagonal.

    Returns
    -------
    (n,) float
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    diag = H.diagonal()
    eps = 1e-12 * max(float(diag.max(initial=0.0)), 1e-12)
    A = (H + sp.diags(damping * diag + eps)).tocsc()
    return spla.splu(A, permc_spec="MMD_AT_PLUS_A").solve(-g)


def apply_step(state: TrackState, delta: np.ndarray) -> TrackState:
    """Left-apply the rotation updates and add the translation and joint updates."""
    Np = len(state.R)
    step = delta[: 6 * Np].reshape(Np, 6)
    R = exp_so3(step[:, :3]) @ state.R
    # Re-orthonormalise: rounding accumulates over hundreds of frames.
    u, _, vt = np.linalg.svd(R)
    R = u @ vt
    return TrackState(R, state.t + step[:, 3:], state.joints + delta[6 * Np :].reshape(-1, 3))


# --- one frame ---------------------------------------------------------------------------


def bone_lengths(joints: np.ndarray) -> np.ndarray:
    """Length of each bone (joint to parent), ``(14,)`` metres, in joint order 1..14."""
    from perfcap.skeleton import PARENTS

    return np.linalg.norm(joints[1:] - joints[PARENTS[1:]], axis=1)


def joints_from_patches(pm: PatchModel, state: TrackState, previous: np.ndarray) -> np.ndarray:
    """Joints read out from the patch transforms by least squares (ALGORITHM.md).

    Each patch k asks for ``gamma_k J_a + (1 - gamma_k) J_b = R_k beta0_k + c_k + t_k``
    with weight kappa_k; a joint no patch speaks for keeps its previous position
    (a weak prior, 1e-6 of the total weight, keeps the system regular).

    Parameters
    ----------
    pm : PatchModel
    state : TrackState
    previous : (15, 3) float, metres

    Returns
    -------
    (15, 3) float, metres
    """
    Np = pm.n_patches
    feet = np.einsum("kab,kb->ka", state.R, pm.beta0) + pm.centres + state.t
    B = np.zeros((Np, N_JOINTS))
    B[np.arange(Np), pm.bone_a] = pm.gamma
    B[np.arange(Np), pm.bone_b] += 1.0 - pm.gamma
    sw = np.sqrt(pm.kappa)[:, None]
    prior = 1e-6 * float(pm.kappa.sum())
    A = np.vstack([sw * B, np.sqrt(prior) * np.eye(N_JOINTS)])
    rhs = np.vstack([sw * feet, np.sqrt(prior) * previous])
    return np.linalg.lstsq(A, rhs, rcond=None)[0]


def _sigma_after(pm: PatchModel, state: TrackState, targets: Targets, assign: Assignments) -> float:
    """sigma from the weighted residuals of the current assignments (EM update)."""
    x = patch_predictions(pm, state, assign.vertex, assign.patch)
    d2 = np.sum((x - targets.points[assign.target]) ** 2, axis=1)
    return float(np.sqrt(np.sum(assign.weight * d2) / (3.0 * assign.weight.sum())))


def fit_frame(pm: PatchModel, targets: Targets, init: TrackState, opts: TrackOptions) -> FitResult:
    """EM registration of the patch model to one frame's targets.

    Parameters
    ----------
    pm : PatchModel
    targets : Targets
        Kept targets (``part = -1`` for unrestricted matching).
    init : TrackState
        Warm start: the previous frame's fit.
    opts : TrackOptions

    Returns
    -------
    FitResult
    """
    start = time.perf_counter()
    bone_term = opts.method == "huang2013"
    e = pm.mean_edge
    state = init.copy()
    history: dict[str, list[float]] = {k: [] for k in ("data", "rigidity", "bone", "total")}
    history["sigma"] = []
    timings = {"e_step": 0.0, "assembly": 0.0, "solve": 0.0}
    if len(targets) == 0:
        return _result(pm, init, history, 0, start, "no-targets", timings)
    sigma = opts.sigma_init * e
    iterations = 0
    for it in range(opts.max_iterations):
        t0 = time.perf_counter()
        stiff = max(opts.stiffness_start * opts.stiffness_decay**it, 1.0)
        it_opts = replace(opts, lambda_r=opts.lambda_r * stiff) if stiff > 1.0 else opts
        assign = e_step(pm, state, targets, sigma, opts)
        t1 = time.perf_counter()
        timings["e_step"] += t1 - t0
        if len(assign) == 0:
            break
        H, g, energy = normal_equations(pm, state, targets, assign, it_opts, bone_term)
        t2 = time.perf_counter()
        delta = solve_step(H, g, opts.damping)
        t3 = time.perf_counter()
        timings["assembly"] += t2 - t1
        timings["solve"] += t3 - t2
        previous_t = state.t
        state = apply_step(state, delta)
        iterations += 1
        for key in ("data", "rigidity", "bone", "total"):
            history[key].append(energy[key])
        history["sigma"].append(sigma)
        sigma = max(
            _sigma_after(pm, state, targets, assign), opts.sigma_min * e, opts.sigma_decay * sigma
        )
        if not np.all(np.isfinite(state.t)):
            break
        if stiff <= 1.0 and np.abs(state.t - previous_t).max() < opts.convergence * e:
            break
    if iterations == 0:
        return _result(pm, init, history, 0, start, "no-targets", timings)
    if not bone_term:
        state.joints = joints_from_patches(pm, state, init.joints)
    status = "ok" if is_plausible(init, state, opts) else "diverged"
    return _result(pm, state, history, iterations, start, status, timings)


def is_plausible(before: TrackState, after: TrackState, opts: TrackOptions) -> bool:
    """False when a fit exploded: non-finite values or a bone length jumped."""
    if not (np.all(np.isfinite(after.t)) and np.all(np.isfinite(after.joints))):
        return False
    old, new = bone_lengths(before.joints), bone_lengths(after.joints)
    return bool(np.all(np.abs(new - old) <= opts.bone_jump * np.maximum(old, 1e-9)))


def _result(
    pm: PatchModel,
    state: TrackState,
    history: dict[str, list[float]],
    iterations: int,
    start: float,
    status: str,
    timings: dict[str, float],
) -> FitResult:
    return FitResult(
        state=state,
        vertices=blend_vertices(pm, state),
        energy={k: np.asarray(v, dtype=np.float64) for k, v in history.items()},
        iterations=iterations,
        seconds=time.perf_counter() - start,
        status=status,
        timings=timings,
    )


def conservative(opts: TrackOptions) -> TrackOptions:
    """Settings for a retry after divergence: stiffer, more damped, smaller basin."""
    return replace(
        opts,
        lambda_r=4.0 * opts.lambda_r,
        damping=max(10.0 * opts.damping, 1e-2),
        sigma_init=0.5 * opts.sigma_init,
        retry=False,
    )


def track_frame(
    pm: PatchModel, targets: Targets, init: TrackState, opts: TrackOptions
) -> FitResult:
    """Track one frame, retrying a diverged fit conservatively when configured.

    A frame whose retry diverges too keeps the previous shape and pose, with status
    ``diverged``; a frame without targets keeps them with status ``no-targets``.
    """
    result = fit_frame(pm, targets, init, opts)
    if result.status != "diverged":
        return result
    if opts.retry:
        second = fit_frame(pm, targets, init, conservative(opts))
        if second.status == "ok":
            second.status = "retried"
            return second
    kept = _result(pm, init, {k: list(v) for k, v in result.energy.items()}, 0, 0.0, "diverged", {})
    kept.iterations = result.iterations
    kept.seconds = result.seconds
    return kept
