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
    joint ``j`` (root included: its 6 unknowns are ``delta[0:6]``; "6 + 3 x 15" would
    count the root rotation twice). It is applied on the *left of the global rotation*,
    ``G_j <- exp([w_j]x) G_j`` for the joint alone, i.e.
    ``L_j <- G_parent^T exp([w_j]x) G_parent L_j`` with ``G_parent`` taken at the
    linearisation point (``L_root <- exp([w_root]x) L_root``). So ``w_j`` rotates the
    whole subtree of ``j`` (its joints and the surface skinned to them) about the current
    ``p_j``, and the Jacobian needs world positions only:
    ``d v / d w_j = -[d_vj]x`` with
    ``d_vj = sum_{i in subtree(j)} W_vi (G_i (v0 - rest_i) + p_i - p_j)``, and
    ``d v / d t = I``. (A right-multiplied, joint-frame update spans the same tangent
    space but needs a frame change per joint in the Jacobian.)

One ICP iteration
    Pose and compute area-weighted vertex normals; pair every target with the nearest
    posed vertex whose normal agrees (dot > ``normal_gate``) among its
    ``MATCH_NEIGHBOURS`` nearest (scipy ``cKDTree``), dropping pairs farther than
    ``max_distance`` mean edges; then one Levenberg-Marquardt step on the dense 48 x 48
    normal equations of the point-to-plane residuals ``n_target . (v - y)``. The damping
    is Marquardt's (``mu`` times the diagonal of ``H``, which makes it independent of
    units, metres vs radians) plus a small floor, so directions no target constrains (a
    limb out of the targets' reach) keep their value instead of making the system
    singular; a step that raises the energy of the current pairs is retried with ten
    times the damping.

Coarse to fine
    The first iteration moves the root only (a rigid alignment removes a global offset
    before limbs may bend towards wrong pairs); then the non-leaf joints, until an
    iteration moves no vertex more than ``leaf_release`` mean edges (or half the
    iterations are spent); then all joints, until no vertex moves more than
    ``convergence`` mean edges. In that last stage every vertex is also paired with its
    nearest agreeing target (``final_matching="both"``).

Measured choices, in the setting of ``tests/test_articulated.py`` (its helpers, more poses):
the built-in tracking body
(5000 vertices, e = 2.0 cm) fitted from the rest pose to 10 000 points sampled on the
full-resolution body, posed with 3-5 random joints rotated 10-20 degrees (40 poses) or
the neck, left shoulder, elbow, hip and knee together (12 poses), the root moved 3 cm;
initial vertex errors 6-37 cm; at most 30 iterations. "Recovered": every vertex within
5 mm of the truth.

===========================================  =========  ====================================
variant                                      recovered  notes
===========================================  =========  ====================================
default                                      52/52      joints <= 0.7 mm; 8-30 it. (median 11)
last stage pairs from targets only           50/52      a hand or foot stuck 3 cm off
pairs from vertices only (``model``)         52/52      joints <= 1.1 mm; median 13 it.
pairs both ways from the start               52/52      but 11/12 on 12 more compound poses
                                                        (one arm ends 77 cm off; default 12/12)
point-to-point residual                      6/52       vertices up to 47 mm off; 22-30 it.
leaves free from the start                   42/52      hands, feet, arms stuck (to 36 cm)
robust gate (median + 3 MADs)                38/52      cuts a misplaced limb's own pairs
no rigid first iteration                     52/52      but 14/16 vs 16/16 when the root is
                                                        also turned 10-20 deg and moved 15 cm
default, 10 iterations                       50/52      worst vertex 18 mm; joints < 1 cm
===========================================  =========  ====================================

Point-to-plane lets the surface slide along itself; point-to-point ties each target to
one vertex (2 cm edges against ~1 cm target spacing), so tangential errors stall.
Nearest-vertex pairs from the targets alone leave hands and feet in shallow local minima
(a foot turned a few degrees about the vertical); pairing the vertices too breaks them,
but doing so from the start left one far-off arm (38 cm initial error) on the wrong
side, hence only in the last stage. A distance gate derived
from the pair distances (median + k MADs) treats a limb that is still 10 cm off as
outliers and removes exactly the pairs that would move it, so the default gate is a
fixed multiple of the mean edge; ``robust_gate`` remains for targets with phantom
volumes. Cost: about 25-35 ms per iteration single-threaded (5000 vertices, 10 000
targets), i.e. 0.25-0.35 s for a 10-iteration frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from perfcap.body import forward_kinematics, skin
from perfcap.rotations import exp_so3, skew
from perfcap.skeleton import N_JOINTS, PARENTS, PART_JOINTS

N_UNKNOWNS = 3 + 3 * N_JOINTS
"""Root translation (3) plus one angle-axis per joint (3 each, root included)."""

MATCH_NEIGHBOURS = 8
"""Nearest posed vertices examined per target for one with an agreeing normal."""

DAMPING_FLOOR = 1e-6
"""Floor of the LM scaling diagonal, as a fraction of its mean (keeps H + mu D regular)."""

LM_RETRIES = 8
"""Damping increases (x 10 each) tried before a stage counts as converged."""

MU_MIN = 1e-12
"""Lower bound of the adaptive LM damping."""

STATUSES = ("ok", "no-targets", "diverged")

MATCHINGS = ("target", "model", "both")
"""Pairing directions of :func:`match_targets`."""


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
        Mean squared residual over each iteration's pairs after its step (before it,
        for an iteration whose step was rejected).
    iterations : int
        Iterations run (fewer than asked when converged).
    seconds : float
        Wall time of the fit.
    status : str
        ``ok``, ``no-targets`` or ``diverged``.
    pairs : int
        (target, vertex) pairs within the gates in the last iteration.
    """

    state: ArticulatedState
    vertices: np.ndarray
    joints: np.ndarray
    energy: np.ndarray
    iterations: int
    seconds: float
    status: str
    pairs: int = 0


# --- geometry helpers ----------------------------------------------------------------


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
    R = exp_so3(delta[3:].reshape(N_JOINTS, 3))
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
    return articulated_jacobian_from_levers(
        _lever_arms(vertices0, skin_weights, rest_joints, joints, glob)
    )


def articulated_jacobian_from_levers(d: np.ndarray) -> np.ndarray:
    """``(m, 3, 48)`` vertex Jacobian from the ``(m, 15, 3)`` lever arms of :func:`_lever_arms`."""
    J = np.empty((len(d), 3, N_UNKNOWNS))
    J[:, :, :3] = np.eye(3)
    # w x d = -[d]x w: each joint's block is minus the skew matrix of its lever arm.
    J[:, :, 3:] = (-skew(d)).transpose(0, 2, 1, 3).reshape(len(d), 3, 3 * N_JOINTS)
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
    v0 = np.asarray(vertices0, dtype=np.float64)
    # Each joint's own prediction of each vertex, weighted: u_vi = W_vi (G_i (v0 - r_i) + p_i).
    offsets = joints - np.einsum("iab,ib->ia", glob, rest_joints)
    rotated = (v0 @ glob.reshape(3 * N_JOINTS, 3).T).reshape(len(v0), N_JOINTS, 3)
    u = W[:, :, None] * (rotated + offsets[None])
    S = SUBTREE @ u  # subtree sums, (m, 15, 3); matmul broadcasts over vertices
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
    # Most points' nearest neighbour agrees already: query one, widen only for the rest.
    dist, idx = tree.query(points, k=1, distance_upper_bound=max_distance)
    found = idx < n_tree  # the query pads misses beyond the bound with index N
    safe = np.where(found, idx, 0)
    agree = found & (np.einsum("tc,tc->t", tree_normals[safe], normals) > normal_gate)
    retry = np.flatnonzero(found & ~agree)
    n_check = min(MATCH_NEIGHBOURS, n_tree)
    if len(retry) and n_check > 1:
        d2, i2 = tree.query(points[retry], k=n_check, distance_upper_bound=max_distance)
        ok2 = i2 < n_tree
        s2 = np.where(ok2, i2, 0)
        agree2 = ok2 & (np.einsum("tkc,tc->tk", tree_normals[s2], normals[retry]) > normal_gate)
        hit = agree2.any(axis=1)
        first = np.argmax(agree2, axis=1)  # neighbours come sorted: first agreeing = nearest
        rows = np.arange(len(retry))
        dist[retry], safe[retry] = d2[rows, first], s2[rows, first]
        agree[retry] = hit
    query = np.flatnonzero(agree)
    return query, safe[query], dist[query]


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
    matching: str = "target",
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
        Over ``target_points``, reused across iterations when pairing from vertices
        (built when missing).
    matching : str
        ``target``: each target with its nearest agreeing vertex (default);
        ``model``: each vertex with its nearest agreeing target; ``both``: the union.

    Returns
    -------
    target : (k,) int
        Target of each pair.
    vertex : (k,) int
        Vertex of each pair.
    """
    far = max_distance * mean_edge
    parts = []
    if matching in ("target", "both"):
        parts.append(
            nearest_agreeing(
                cKDTree(posed), posed_normals, target_points, target_normals, far, normal_gate
            )
        )
    if matching in ("model", "both"):
        tree = cKDTree(target_points) if target_tree is None else target_tree
        v2, t2, d2 = nearest_agreeing(tree, target_normals, posed, posed_normals, far, normal_gate)
        parts.append((t2, v2, d2))
    target, vertex, d = (np.concatenate(x) for x in zip(*parts, strict=True))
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


def _residual_jacobian(
    vertices0: np.ndarray,
    skin_weights: np.ndarray,
    rest_joints: np.ndarray,
    state: ArticulatedState,
    joints: np.ndarray,
    vertex: np.ndarray,
    normals: np.ndarray,
    point_to_plane: bool,
) -> np.ndarray:
    """Jacobian of the residuals of matches ``vertex`` (target normals ``normals``).

    Returns ``(k, 48)`` rows for point-to-plane, ``(3 k, 48)`` for point-to-point.
    """
    # Lever arms only at the matched vertices, shared by all targets of one vertex.
    uv, row = np.unique(vertex, return_inverse=True)
    _, glob = forward_kinematics(rest_joints, state.local_rotations, state.root_translation)
    d = _lever_arms(vertices0[uv], skin_weights[uv], rest_joints, joints, glob)[row]
    if not point_to_plane:
        return articulated_jacobian_from_levers(d).reshape(-1, N_UNKNOWNS)
    # n . (w x d) = w . (d x n): one row per target without forming the (k, 3, 48) array.
    # The cross product is spelt out: np.cross is several times slower at this shape.
    rows = np.empty((len(d), N_UNKNOWNS))
    rows[:, :3] = normals
    rot = rows[:, 3:].reshape(len(d), N_JOINTS, 3)
    nx, ny, nz = (normals[:, None, c] for c in range(3))
    rot[..., 0] = d[..., 1] * nz - d[..., 2] * ny
    rot[..., 1] = d[..., 2] * nx - d[..., 0] * nz
    rot[..., 2] = d[..., 0] * ny - d[..., 1] * nx
    return rows


def _energy(r: np.ndarray) -> float:
    """Mean squared residual over matches (m^2)."""
    return float(np.sum(r * r) / max(len(r), 1))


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
    matching: str = "target",
    final_matching: str = "both",
    hold_leaves: bool = True,
    leaf_release: float = 0.1,
) -> ArticulatedFit:
    """Fit the skinned skeleton to one frame's oriented target points by ICP.

    Method and measured defaults in the module docstring.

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
        Points to fit (e.g. hull vertices); ``n`` may be 0.
    target_normals : (n, 3) float
        Their outward normals (normalised here).
    init : ArticulatedState
        Starting pose (the previous frame's fit, or the rest pose).
    mean_edge : float, metres
        Mean edge length of the reference mesh: the unit of the gates and of the
        stopping rules.
    iterations : int
        Maximum ICP iterations (each: pair, one LM step).
    normal_gate : float
        Minimum dot product between a target's normal and its vertex's posed normal.
    damping : float
        Initial Levenberg-Marquardt ``mu`` of ``(H + mu D) delta = -g`` (``D`` the
        diagonal of ``H`` plus a floor); x 1/3 after a successful step, x 10 per retry.
    point_to_plane : bool
        Residual ``n_target . (v - y)`` (default) instead of ``v - y``.
    rigid_first : bool
        Move the root only (rotation and translation) in the first iteration.
    convergence : float
        Stop once an iteration with all joints free moves no vertex more than this
        many mean edges.
    max_distance : float
        Pairs farther apart than this many mean edges are dropped.
    robust_gate : float, optional
        Also drop pairs beyond the median pair distance plus this many scaled MADs.
    matching : str
        Pairing of the rigid and held stages: ``target`` (default), ``model`` or
        ``both`` (see :func:`match_targets`).
    final_matching : str
        Pairing once all joints are free (default ``both``).
    hold_leaves : bool
        Keep the leaf joints (head, wrists, ankles) fixed relative to their parents
        until the rest of the skeleton has settled.
    leaf_release : float
        The held stage ends once an iteration moves no vertex more than this many
        mean edges (or after half the iterations).

    Returns
    -------
    ArticulatedFit
        ``no-targets`` (no target, or none paired in the first iteration) and
        ``diverged`` (a non-finite pose, or a final energy above four times the first
        iteration's) return the init pose.

    Raises
    ------
    ValueError
        Inconsistent array shapes, a non-positive ``mean_edge`` or an unknown
        ``matching``.
    """
    start = time.perf_counter()
    v0 = np.asarray(vertices0, dtype=np.float64)
    W = np.asarray(skin_weights, dtype=np.float64)
    rest = np.asarray(rest_joints, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    y = np.asarray(target_points, dtype=np.float64).reshape(-1, 3)
    m = np.asarray(target_normals, dtype=np.float64).reshape(-1, 3)
    e = float(mean_edge)
    if v0.ndim != 2 or v0.shape[1] != 3 or W.shape != (len(v0), N_JOINTS):
        raise ValueError(
            f"expected vertices0 (V, 3) and skin_weights (V, {N_JOINTS}), "
            f"got {v0.shape} and {W.shape}"
        )
    if rest.shape != (N_JOINTS, 3) or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(
            f"expected rest_joints ({N_JOINTS}, 3) and faces (F, 3), "
            f"got {rest.shape} and {faces.shape}"
        )
    if m.shape != y.shape:
        raise ValueError(f"target normals {m.shape} do not match target points {y.shape}")
    if not e > 0:
        raise ValueError(f"mean_edge must be positive, got {mean_edge}")
    for name, value in (("matching", matching), ("final_matching", final_matching)):
        if value not in MATCHINGS:
            raise ValueError(f"unknown {name} {value!r}; valid: {', '.join(MATCHINGS)}")
    length = np.linalg.norm(m, axis=1, keepdims=True)
    m = m / np.where(length > 0, length, 1.0)
    posed0, joints0, _ = pose_articulated(v0, W, rest, init)
    posed, joints = posed0, joints0

    def done(state, posed, joints, energy, status, pairs=0):
        return ArticulatedFit(
            state=state,
            vertices=posed,
            joints=joints,
            energy=np.asarray(energy, dtype=np.float64),
            iterations=len(energy),
            seconds=time.perf_counter() - start,
            status=status,
            pairs=pairs,
        )

    if len(y) == 0:
        return done(init, posed, joints, [], "no-targets")

    # Stages of the coarse-to-fine schedule: the free unknowns of each.
    stages = [np.arange(6)] if rigid_first else []
    if hold_leaves:
        body = 3 + 3 * np.asarray(PART_JOINTS)[:, None] + np.arange(3)
        stages.append(np.concatenate([np.arange(3), body.ravel()]))
    stages.append(np.arange(N_UNKNOWNS))
    stage, stage_start = 0, 0
    state, mu, energy, matched = init, float(damping), [], 0
    # Built once: the targets do not move (used when vertices look for targets).
    target_tree = None if matching == final_matching == "target" else cKDTree(y)
    for it in range(iterations):
        free = stages[stage]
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
            final_matching if stage == len(stages) - 1 else matching,
        )
        matched = len(target)
        if matched == 0:
            break
        yt, mt = y[target], m[target]
        r = _residuals(posed[vertex], yt, mt, point_to_plane)
        e_old = _energy(r)
        J = _residual_jacobian(v0, W, rest, state, joints, vertex, mt, point_to_plane)[:, free]
        H = J.T @ J / matched
        g = J.T @ r.reshape(-1) / matched
        # Marquardt scaling makes the damping unit-free (metres vs radians); the floor
        # keeps directions no target sees (zero columns) from making H + mu D singular.
        D = np.diag(H) + DAMPING_FLOOR * max(float(np.mean(np.diag(H))), 1e-30)
        accepted = False
        for _ in range(LM_RETRIES):
            step = np.zeros(N_UNKNOWNS)
            step[free] = np.linalg.solve(H + mu * np.diag(D), -g)
            trial = apply_update(state, step, rest)
            t_posed, t_joints, _ = pose_articulated(v0, W, rest, trial)
            e_new = _energy(_residuals(t_posed[vertex], yt, mt, point_to_plane))
            if np.isfinite(e_new) and e_new <= e_old:
                accepted = True
                break
            mu *= 10.0
        last = stage == len(stages) - 1
        if not accepted:
            # No step lowers the energy of these matches: this stage has converged.
            energy.append(e_old)
            if last:
                break
            stage, stage_start = stage + 1, it + 1
            continue
        mu = max(mu / 3.0, MU_MIN)
        move = float(np.max(np.linalg.norm(t_posed - posed, axis=1)))
        state, posed, joints = trial, t_posed, t_joints
        energy.append(e_new)
        if last:
            if move < convergence * e:
                break
        elif (
            len(free) == 6  # the rigid stage is a single iteration
            or move < leaf_release * e
            or it + 1 - stage_start >= max(iterations // 2 - 1, 1)
        ):
            stage, stage_start = stage + 1, it + 1

    if not energy and iterations > 0:
        # Nothing paired even once (targets all beyond the gates): nothing was fitted.
        return done(init, posed0, joints0, [], "no-targets")
    finite = np.all(np.isfinite(state.local_rotations)) and np.all(
        np.isfinite(state.root_translation)
    )
    if not finite or (energy and energy[-1] > energy[0] * 4.0):
        return done(init, posed0, joints0, energy, "diverged", matched)
    return done(state, posed, joints, energy, "ok", matched)
