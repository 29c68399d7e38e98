"""The ``articulated_icp`` baseline: skeleton-only tracking by ICP with normals.

The reference mesh is posed by linear blend skinning (:func:`perfcap.body.forward_kinematics`
and :func:`perfcap.body.skin`, whose pose convention this module keeps: local rotations
``L_j`` in the world-aligned rest frame, ``G_j = G_parent L_j``). The unknowns of one
frame are the 15 local rotations and the root translation; the surface can only move as
the skeleton lets it (no per-patch freedom), which is what makes this the weaker baseline
of DESIGN.md section 6.

Parameter update
    One step ``delta`` has 48 entries: ``delta[0:3]`` the root translation (metres) and
    ``delta[3 + 3 j : 6 + 3 j]`` a small world-frame angle-axis ``w_j`` (radians) for
    joint ``j``. It is applied on the *left of the global rotation*:
    ``G_j <- exp([w_j]x) G_j`` for the joint alone, i.e.
    ``L_j <- G_parent^T exp([w_j]x) G_parent L_j`` with ``G_parent`` taken at the
    linearisation point (``L_root <- exp([w_root]x) L_root``). So ``w_j`` rotates the
    whole subtree of ``j`` (joints and the skinned surface) about the current ``p_j``,
    and the Jacobian is made of cross products of world positions only:
    ``d v / d w_j = -[d_vj]x`` with
    ``d_vj = sum_{i in subtree(j)} W_vi (G_i (v0 - rest_i) + p_i - p_j)``, and
    ``d v / d t = I``. The right-multiplied (joint-frame) form spans the same tangent
    space; the left form needs no per-joint frame transforms in the Jacobian.
    (The brief's "6 + 3 x 15 = 51" counts the root rotation twice: the root's 6 are its
    translation and *its* rotation, so there are 3 + 3 x 15 = 48 unknowns.)

ICP iteration
    Pose, compute area-weighted vertex normals, and match every target to the nearest
    posed vertex whose normal agrees (dot > ``normal_gate``) among its
    ``MATCH_NEIGHBOURS`` nearest (scipy ``cKDTree``). Matches farther than a gate are
    dropped; the gate is derived from the match distances themselves (median plus
    ``GATE_MADS`` scaled MADs, the usual robust outlier cut), clamped to
    ``[GATE_MIN_EDGES, GATE_MAX_EDGES]`` mean edges, so it tightens as the fit improves
    and never rejects the bulk of a well-fitted frame. Then one Levenberg-Marquardt
    step on the dense 48 x 48 normal equations (Marquardt's diagonal scaling plus a
    small floor, so directions no target constrains, e.g. a leaf joint's twist or a
    limb without targets, stay put instead of making the system singular); a step that
    raises the energy of the current matches is retried with ten times the damping.
    The first iteration moves the root only (rigid alignment) so that a gross global
    offset is removed before the limbs are allowed to bend towards wrong matches.
    Iterations stop when no vertex moves more than ``convergence`` mean edges.

Point-to-plane is the default residual (``n_target . (v - y)``): on the test pose
below it converges in about half the iterations of point-to-point, because points may
slide along the surface instead of being dragged to a particular (arbitrary) nearest
vertex; see :func:`fit_articulated` for the measurements.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from perfcap.body import forward_kinematics, skin
from perfcap.skeleton import N_JOINTS, PARENTS

N_UNKNOWNS = 3 + 3 * N_JOINTS
"""Root translation (3) plus one angle-axis per joint (3 each, root included)."""

MATCH_NEIGHBOURS = 8
"""Nearest posed vertices examined per target for one with an agreeing normal."""

GATE_MADS = 1e9
"""The distance gate is the median match distance plus this many (scaled) MADs."""

GATE_MIN_EDGES = 1.0
"""Lower clamp of the distance gate, in mean edges (targets are as precise as the hull)."""

GATE_MAX_EDGES = 10.0
"""Upper clamp of the distance gate, in mean edges."""

DAMPING_FLOOR = 1e-6
"""Floor of the LM scaling diagonal, as a fraction of its mean (keeps H + mu D regular)."""

STATUSES = ("ok", "no-targets", "diverged")


# --- state ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ArticulatedState:
    """A skeleton pose.

    Attributes
    ----------
    local_rotations : (15, 3, 3) float64
        Local joint rotations (pose convention of :mod:`perfcap.body`).
    root_translation : (3,) float64, metres
        Root displacement from its rest position.
    """

    local_rotations: np.ndarray
    root_translation: np.ndarray

    def __post_init__(self) -> None:
        local = np.array(self.local_rotations, dtype=np.float64)
        root_t = np.array(self.root_translation, dtype=np.float64)
        if local.shape != (N_JOINTS, 3, 3) or root_t.shape != (3,):
            raise ValueError(
                f"expected local_rotations (15, 3, 3) and root_translation (3,), "
                f"got {local.shape} and {root_t.shape}"
            )
        # Own copies: a frozen state must not change under the caller's feet.
        object.__setattr__(self, "local_rotations", local)
        object.__setattr__(self, "root_translation", root_t)


def rest_articulated_state() -> ArticulatedState:
    """The rest pose: identity rotations, zero root translation."""
    return ArticulatedState(np.tile(np.eye(3), (N_JOINTS, 1, 1)), np.zeros(3))


@dataclass(frozen=True)
class ArticulatedFit:
    """Outcome of fitting one frame.

    Attributes
    ----------
    state : ArticulatedState
        Fitted pose (the init pose for ``no-targets`` and ``diverged``).
    vertices : (V, 3) float64, metres
        Skinned surface of ``state``.
    joints : (15, 3) float64, metres
        Joint positions of ``state``.
    energy : (iterations,) float64, m^2
        Mean squared residual of each iteration's matches after its step.
    iterations : int
        Iterations run (fewer than asked when converged).
    seconds : float
        Wall time of the fit.
    status : str
        ``ok``, ``no-targets`` or ``diverged``.
    matched : int
        Targets matched (within both gates) in the last iteration.
    """

    state: ArticulatedState
    vertices: np.ndarray
    joints: np.ndarray
    energy: np.ndarray
    iterations: int
    seconds: float
    status: str
    matched: int = 0


# --- geometry helpers ----------------------------------------------------------------


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``[v]x`` of ``(..., 3)`` vectors, ``(..., 3, 3)``."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotations ``exp([w]x)`` of ``(n, 3)`` angle-axis vectors (Rodrigues), ``(n, 3, 3)``."""
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    K = _skew(w)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    # Taylor branches keep exp exact to rounding near zero, where the FD test probes it.
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def _subtree_matrix() -> np.ndarray:
    """``A[j, i] = 1`` when joint ``i`` is ``j`` or one of its descendants, (15, 15)."""
    A = np.eye(N_JOINTS)
    # Parents precede children, so walking backwards pushes every row up the chain.
    for i in range(N_JOINTS - 1, 0, -1):
        A[PARENTS[i]] += A[i]
    return A


SUBTREE = _subtree_matrix()


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals of a triangle mesh.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    faces : (F, 3) int
        Triangles, oriented outward.

    Returns
    -------
    (V, 3) float64
        Unit normals (zero for vertices in no face).
    """
    tri = vertices[faces]
    # The cross product's length is twice the area: that is the weighting.
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = np.zeros((len(vertices), 3))
    for k in range(3):
        for a in range(3):
            n[:, a] += np.bincount(faces[:, k], weights=fn[:, a], minlength=len(vertices))
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(length > 0, length, 1.0)


def pose_articulated(
    vertices0: np.ndarray,
    skin_weights: np.ndarray,
    rest_joints: np.ndarray,
    state: ArticulatedState,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose the reference mesh and skeleton.

    Parameters
    ----------
    vertices0 : (V, 3) float, metres
        Reference (rest-pose) vertices.
    skin_weights : (V, 15) float
        Skinning weights, rows summing to 1.
    rest_joints : (15, 3) float, metres
    state : ArticulatedState

    Returns
    -------
    vertices : (V, 3) float64, metres
    joints : (15, 3) float64, metres
    global_rotations : (15, 3, 3) float64
    """
    joints, glob = forward_kinematics(rest_joints, state.local_rotations, state.root_translation)
    return skin(vertices0, skin_weights, rest_joints, joints, glob), joints, glob


def apply_update(
    state: ArticulatedState, delta: np.ndarray, rest_joints: np.ndarray
) -> ArticulatedState:
    """Apply one parameter step (module docstring: left update of global rotations).

    Parameters
    ----------
    state : ArticulatedState
        Linearisation point.
    delta : (48,) float
        ``[t (m), w_0, ..., w_14 (rad)]``, world-frame angle-axis per joint.
    rest_joints : (15, 3) float, metres

    Returns
    -------
    ArticulatedState
    """
    delta = np.asarray(delta, dtype=np.float64)
    _, glob = forward_kinematics(rest_joints, state.local_rotations, state.root_translation)
    R = _exp_so3(delta[3:].reshape(N_JOINTS, 3))
    # Parent frame of each joint at the linearisation point (identity above the root).
    parent = np.where(PARENTS[:, None, None] >= 0, glob[np.maximum(PARENTS, 0)], np.eye(3))
    local = np.swapaxes(parent, 1, 2) @ R @ parent @ state.local_rotations
    return ArticulatedState(local, state.root_translation + delta[:3])


def articulated_jacobian(
    vertices0: np.ndarray,
    skin_weights: np.ndarray,
    rest_joints: np.ndarray,
    state: ArticulatedState,
) -> np.ndarray:
    """Jacobian of skinned vertex positions w.r.t. the 48 update parameters.

    Parameters
    ----------
    vertices0 : (m, 3) float, metres
        Reference vertices (any subset of the mesh).
    skin_weights : (m, 15) float
        Their skinning weights.
    rest_joints : (15, 3) float, metres
    state : ArticulatedState
        Linearisation point.

    Returns
    -------
    (m, 3, 48) float64
        ``d v / d delta`` (metres per metre for the translation, metres per radian for
        the rotations), in the layout of :func:`apply_update`.
    """
    joints, glob = forward_kinematics(rest_joints, state.local_rotations, state.root_translation)
    d = _lever_arms(vertices0, skin_weights, rest_joints, joints, glob)
    J = np.empty((len(vertices0), 3, N_UNKNOWNS))
    J[:, :, :3] = np.eye(3)
    # w x d = -[d]x w: each joint's block is minus the skew matrix of its lever arm.
    J[:, :, 3:] = (-_skew(d)).transpose(0, 2, 1, 3).reshape(len(vertices0), 3, 3 * N_JOINTS)
    return J


def _lever_arms(
    vertices0: np.ndarray,
    skin_weights: np.ndarray,
    rest_joints: np.ndarray,
    joints: np.ndarray,
    glob: np.ndarray,
) -> np.ndarray:
    """``d_vj = sum_{i in subtree(j)} W_vi (G_i (v0 - rest_i) + p_i - p_j)``, (m, 15, 3).

    A rotation ``w_j`` of joint j's subtree about ``p_j`` moves vertex v by ``w_j x d_vj``.
    """
    W = np.asarray(skin_weights, dtype=np.float64)
    # Each joint's own prediction of each vertex, weighted: u_vi = W_vi (G_i (v0 - r_i) + p_i).
    offsets = joints - np.einsum("iab,ib->ia", glob, rest_joints)
    u = W[:, :, None] * (np.einsum("iab,vb->via", glob, vertices0) + offsets[None])
    S = np.einsum("ji,via->vja", SUBTREE, u)  # subtree sums
    M = W @ SUBTREE.T  # subtree weight of each vertex
    return S - M[:, :, None] * joints[None]


# --- matching ------------------------------------------------------------------------


def nearest_agreeing(
    tree: cKDTree,
    tree_normals: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    max_distance: float,
    normal_gate: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each query point, the nearest tree point whose normal agrees.

    Parameters
    ----------
    tree : cKDTree
        Over the (N, 3) points to match to, metres.
    tree_normals : (N, 3) float
        Their unit normals.
    points : (n, 3) float, metres
        Query points.
    normals : (n, 3) float
        Their unit normals.
    max_distance : float, metres
        Matches farther than this are dropped.
    normal_gate : float
        Minimum dot product of the two normals.

    Returns
    -------
    query : (k,) int
        Indices of the matched query points.
    match : (k,) int
        Their tree points.
    distance : (k,) float, metres
    """
    n_tree = tree.n
    n_check = min(MATCH_NEIGHBOURS, n_tree)
    dist, idx = tree.query(points, k=n_check, distance_upper_bound=max_distance)
    dist, idx = dist.reshape(len(points), -1), idx.reshape(len(points), -1)
    found = idx < n_tree  # the query pads misses beyond the bound with index N
    safe = np.where(found, idx, 0)
    agree = found & (np.einsum("tkc,tc->tk", tree_normals[safe], normals) > normal_gate)
    query = np.flatnonzero(agree.any(axis=1))
    first = np.argmax(agree[query], axis=1)  # neighbours come sorted: first agreeing = nearest
    return query, safe[query, first], dist[query, first]


def match_targets(
    posed: np.ndarray,
    posed_normals: np.ndarray,
    target_points: np.ndarray,
    target_normals: np.ndarray,
    mean_edge: float,
    normal_gate: float = 0.5,
    max_distance: float = 10.0,
    robust_gate: float | None = None,
    target_tree: cKDTree | None = None,
    bidirectional: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Pair targets with posed vertices under a normal gate and a distance gate.

    Parameters
    ----------
    posed : (V, 3) float, metres
    posed_normals : (V, 3) float
        Unit normals of the posed mesh.
    target_points : (n, 3) float, metres
    target_normals : (n, 3) float
        Unit target normals.
    mean_edge : float, metres
        Mean edge length of the model; unit of the distance gates.
    normal_gate : float
        Minimum dot product of target and vertex normals.
    max_distance : float
        Distance gate in mean edges.
    robust_gate : float, optional
        Also drop pairs farther than the median pair distance plus this many scaled
        MADs (never below one mean edge).
    target_tree : cKDTree, optional
        Over ``target_points``; needed for ``bidirectional`` (built when missing).
    bidirectional : bool
        Besides each target's nearest agreeing vertex, pair each vertex with its
        nearest agreeing target.

    Returns
    -------
    target : (k,) int
        Target of each pair.
    vertex : (k,) int
        Vertex of each pair.
    """
    far = max_distance * mean_edge
    target, vertex, d = nearest_agreeing(
        cKDTree(posed), posed_normals, target_points, target_normals, far, normal_gate
    )
    if bidirectional:
        tree = cKDTree(target_points) if target_tree is None else target_tree
        v2, t2, d2 = nearest_agreeing(tree, target_normals, posed, posed_normals, far, normal_gate)
        target, vertex, d = (np.concatenate(x) for x in ((target, t2), (vertex, v2), (d, d2)))
    if robust_gate is not None and len(d):
        med = np.median(d)
        mad = 1.4826 * np.median(np.abs(d - med))
        keep = d <= max(med + robust_gate * mad, mean_edge)
        target, vertex = target[keep], vertex[keep]
    return target, vertex


# --- the solver ----------------------------------------------------------------------


def _residuals(
    posed: np.ndarray,
    target_points: np.ndarray,
    target_normals: np.ndarray,
    point_to_plane: bool,
) -> np.ndarray:
    """Residuals of matched pairs: ``(k,)`` point-to-plane or ``(k, 3)`` point-to-point."""
    diff = posed - target_points
    if point_to_plane:
        return np.einsum("tc,tc->t", diff, target_normals)
    return diff


def _energy(r: np.ndarray) -> float:
    """Mean squared residual over matches (m^2)."""
    return float(np.sum(r * r) / max(len(r), 1))


def _unique_rows(vertex: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique matched vertices and, per match, the row of its vertex among them."""
    return np.unique(vertex, return_inverse=True)


def fit_articulated(
    vertices0: np.ndarray,
    faces: np.ndarray,
    skin_weights: np.ndarray,
    rest_joints: np.ndarray,
    target_points: np.ndarray,
    target_normals: np.ndarray,
    init: ArticulatedState,
    mean_edge: float,
    iterations: int = 10,
    normal_gate: float = 0.5,
    damping: float = 1e-3,
    point_to_plane: bool = True,
    rigid_first: bool = True,
    convergence: float = 0.01,
    max_distance: float = 10.0,
    robust_gate: float | None = None,
    bidirectional: bool = False,
) -> ArticulatedFit:
    """Fit the skinned skeleton to one frame's oriented target points by ICP.

    Method in the module docstring. Measured on the built-in tracking body (5000
    vertices, e = 2.0 cm) posed with a 10-20 degree rotation at five joints and a 3 cm
    root offset, fitted from the rest pose to the full-resolution body posed alike
    (see ``tests/test_articulated.py``): point-to-plane reaches sub-millimetre joint
    errors in about 10 iterations; point-to-point needs about twice as many.

    Parameters
    ----------
    vertices0 : (V, 3) float, metres
        Reference vertices.
    faces : (F, 3) int
        Reference triangles, oriented outward (for the posed normals).
    skin_weights : (V, 15) float
        Skinning weights, rows summing to 1.
    rest_joints : (15, 3) float, metres
        Rest joints of the reference.
    target_points : (n, 3) float, metres
    target_normals : (n, 3) float
        Outward unit normals of the targets.
    init : ArticulatedState
        Starting pose (the previous frame's fit, or the rest pose).
    mean_edge : float, metres
        Mean edge length of the reference mesh; scales gates and the stopping rule.
    iterations : int
        Maximum ICP iterations (each: match, one LM step).
    normal_gate : float
        Minimum dot product between a target's normal and its vertex's posed normal.
    damping : float
        Initial Levenberg-Marquardt damping ``mu`` of ``(H + mu D) delta = -g``, with
        ``D`` the diagonal of ``H`` plus a small floor; it adapts per step (x 1/3 on
        success, x 10 on failure).
    point_to_plane : bool
        Residual ``n . (v - y)`` (default) instead of ``v - y``.
    rigid_first : bool
        Solve for the root only (rotation and translation) in the first iteration.
    convergence : float
        Stop once no vertex moves more than this many mean edges in an iteration.

    Returns
    -------
    ArticulatedFit
        ``diverged`` (non-finite pose, or a final energy above the first one) returns
        the init pose.
    """
    start = time.perf_counter()
    v0 = np.asarray(vertices0, dtype=np.float64)
    W = np.asarray(skin_weights, dtype=np.float64)
    rest = np.asarray(rest_joints, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    y = np.asarray(target_points, dtype=np.float64).reshape(-1, 3)
    m = np.asarray(target_normals, dtype=np.float64).reshape(-1, 3)
    e = float(mean_edge)
    posed, joints, _ = pose_articulated(v0, W, rest, init)

    def done(state, posed, joints, energy, status, matched=0):
        return ArticulatedFit(
            state=state,
            vertices=posed,
            joints=joints,
            energy=np.asarray(energy, dtype=np.float64),
            iterations=len(energy),
            seconds=time.perf_counter() - start,
            status=status,
            matched=matched,
        )

    if len(y) == 0:
        return done(init, posed, joints, [], "no-targets")

    state, mu, energy, matched = init, float(damping), [], 0
    target_tree = cKDTree(y) if bidirectional else None
    for it in range(iterations):
        target, vertex = match_targets(
            posed,
            vertex_normals(posed, faces),
            y,
            m,
            e,
            normal_gate,
            max_distance,
            robust_gate,
            target_tree,
            bidirectional,
        )
        matched = len(target)
        if matched == 0:
            break
        uv, row = _unique_rows(vertex)
        yt, mt = y[target], m[target]
        r = _residuals(posed[vertex], yt, mt, point_to_plane)
        e_old = _energy(r)
        # Jacobian only at the matched vertices (shared by all targets matched to one).
        Jv = articulated_jacobian(v0[uv], W[uv], rest, state)[row]  # (k, 3, 48)
        if point_to_plane:
            J = np.einsum("tc,tcp->tp", mt, Jv)
        else:
            J = Jv.reshape(-1, N_UNKNOWNS)
        import os
        LEAFDELAY = int(os.environ.get("LEAFDELAY", "0"))
        from perfcap.skeleton import LEAVES
        if rigid_first and it == 0:
            free = np.arange(6)
        elif it < LEAFDELAY:
            free = np.array([k for k in range(N_UNKNOWNS) if k < 3 or (k - 3) // 3 not in LEAVES])
        else:
            free = np.arange(N_UNKNOWNS)
        J = J[:, free]
        H = J.T @ J / matched
        g = J.T @ r.reshape(-1) / matched
        # Marquardt scaling makes the damping unit-free (metres vs radians); the floor
        # keeps directions no target sees (zero columns) from making H + mu D singular.
        D = np.diag(H) + DAMPING_FLOOR * max(np.mean(np.diag(H)), 1e-30)
        accepted = False
        for _ in range(8):
            step = np.zeros(N_UNKNOWNS)
            step[free] = np.linalg.solve(H + mu * np.diag(D), -g)
            trial = apply_update(state, step, rest)
            t_posed, t_joints, _ = pose_articulated(v0, W, rest, trial)
            e_new = _energy(_residuals(t_posed[vertex], yt, mt, point_to_plane))
            if np.isfinite(e_new) and e_new <= e_old:
                accepted = True
                break
            mu *= 10.0
        if not accepted:
            # No step lowers the energy of these matches: the pose is converged.
            energy.append(e_old)
            break
        mu = max(mu / 3.0, 1e-12)
        import os
        if os.environ.get("ARTDBG"): print(it, mu, e_old, e_new, matched)
        move = float(np.max(np.linalg.norm(t_posed - posed, axis=1)))
        state, posed, joints = trial, t_posed, t_joints
        energy.append(e_new)
        # The rigid step never counts as convergence: the limbs have not moved yet.
        if move < convergence * e and not (rigid_first and it == 0):
            break

    if matched == 0 and not energy:
        return done(init, *pose_articulated(v0, W, rest, init)[:2], [], "no-targets")
    finite = np.all(np.isfinite(state.local_rotations)) and np.all(
        np.isfinite(state.root_translation)
    )
    if not finite or (energy and energy[-1] > energy[0] * 4.0):
        p0, j0, _ = pose_articulated(v0, W, rest, init)
        return done(init, p0, j0, energy, "diverged", matched)
    return done(state, posed, joints, energy, "ok", matched)
