"""Tracking: deform the reference mesh and move the skeleton to fit one frame's targets.

Methods (``TrackOptions.method``):

``huang2013`` (default)
    Huang, Boyer & Ilic (3DV 2013): EM over soft assignments of the kept targets to the
    patches of their body part (near-joint targets also to the adjacent parts), with an
    outlier class and a normal gate; the M-step is one Gauss-Newton step on 6 unknowns
    per patch (a small rotation applied on the left, ``R <- exp([w]x) R``, and a
    translation) and 3 per joint, minimising
    ``E = lambda_r E_r + lambda_d E_data + lambda_b E_bone + lambda_l E_skeleton +
    lambda_s E_silhouette``.
``cagniart2010``
    Cagniart, Boyer & Ilic (2010): the same patch tracker on all hull points, with no
    partition and no bone or skeleton term; joints are read out afterwards by least
    squares from the patch transforms through the bone binding.
``articulated_icp``
    Skeleton only (see :mod:`perfcap.articulated`).

Each energy term is a weighted *mean* of squared residuals (divided by the sum of its
weights), so the lambdas keep their meaning whatever the mesh resolution, the number
of patches or the number of targets. Residuals are in metres.

Departures from the published formulation
-----------------------------------------
:meth:`TrackOptions.paper` restores it. Each change below fixes a failure measured
with ``benchmarks/bench_track.py`` on the synthetic sequences (8 views 1024x768 and 4
noisy views; numbers are mean joint errors over 14 joints, 20-30 frames):

- **Rigid skeleton** (``lambda_l``). The bone term only asks each patch's foot to lie
  on its bone at ``gamma``; with free joints a whole limb can slide along itself with
  its joints, the bone lengths jitter (2.5 cm SD on the upper arms) and, as frames
  pass, whole chains end up displaced (legs 6 cm up in jumping jacks). The skeleton
  is a tree of rigid parts, so the distances between the joints of each part (its
  joint and its children's) keep their reference values: 30 frames of jumping jacks
  with the true surface as targets 13.5 -> 5.6 mm, from the hull 24 -> 13 mm.
- **Point-to-plane data** (``tangential_weight`` 0.1). Nearest-vertex correspondences
  are wrong *along* the surface by about the motion; their tangential residuals anchor
  the surface where it was (ICP's sliding problem): after a 5 cm whole-body motion
  (first frame of the CMU clip) the joints were still 37 mm off after 30 iterations,
  11-14 mm with a tangential weight of 0.02-0.1. Weighing the tangential part by 0.1
  lets the normal residuals slide the surface (the rigidity, bone and skeleton terms
  hold the tangential directions): CMU clip 31 -> 8.5 mm, noisy 4-view jumping jacks
  17 -> 7 mm. The data mean is rescaled by ``3 / (1 + 2 mu)`` (the effective
  dimensions of the metric). ``lambda_d`` from 1.5 to 4 was about equally accurate on
  every sequence (2 and 3 within 0.3 mm and 0.2 % overlap of each other), but the
  noisy 4-view jumping jacks lose track at 1 (28 mm) and 0.4 (74 mm): the default 3
  keeps a factor 2-3 from that edge.
- **Soft rigidity across joints** (``joint_rigidity`` 0.3). The rigidity residuals of
  two neighbouring patches on different parts resist their relative turn, so a bend
  away from the reference pose costs energy that only the data can pay: where the data
  are thin (a 4-view hull around a punching arm), the fit bends the limb back toward
  the reference. From the true pose of such a frame, with only true-surface targets,
  the elbow drifted 73 mm off at full weight, 26 mm at 0.3 and 9 mm at 0.1. The
  skeleton terms hold the joint together. Below 0.3 noisy data bend the joints instead
  (4 noisy views: jumping jacks 2.8 mm at 0.3, 3.1 at 0.1), and on boxing clips of
  other bodies 0.3 lost fewer frames (the longest run over 10 cm 3 / 9 at 0.1, 2 / 4 at
  0.3, two subjects on 4 noisy views).
- **Stronger bone binding** (``lambda_b`` 10): the surface follows the rigid skeleton
  instead of dragging it (CMU clip 9.4 -> 8.1 mm, noisy kick 6.0 -> 5.1 mm).
- **Stiff start** (``stiffness_start`` 16, halved per iteration): the first
  iterations move patches nearly rigidly, before correspondences are trusted
  (ALGORITHM.md's observation that the EM locks into wrong matches under large
  motions; 6.2 -> 5.3 mm on jumping jacks).
- **Constant velocity** (``velocity`` 1, :func:`predict_state`): each frame starts
  from the previous fit moved on by the last frame's per-patch rigid motion; one
  iteration fewer per frame and 8.7 -> 8.1 mm on the CMU clip. Not out of a frame a
  recovery corrected (:data:`perfcap.recovery.CORRECTED`): the motion into it is the
  correction, and carried on it flung a found arm off again (the CMU clip at 2x on 4
  views, the frame after a recovery: wrist 154 -> 37 mm; the fast clips' means within
  +-2 mm either way).
- **sigma floor 0.3 e** (was 0.5 e): with point-to-plane residuals the floor is no
  longer needed to absorb the vertex spacing, only the hull's voxel quantisation
  (``h / sqrt(12)``, 3 mm at 1 cm voxels); 0.3 e is about twice that at ``e`` = 2 cm
  and lowers the joint error on clean data (CMU clip 6.0 -> 4.9 mm, crossed arms
  4.0 -> 1.6 mm, overlap 2.9 -> 2.3 % and 1.7 -> 1.3 %); 0.2 e loses track in jumping
  jacks.
- **Silhouette term** (``lambda_s`` 30, :mod:`perfcap.silhouette`). The hull only bounds
  the body from outside, so a surface fitted to it alone is inflated: on noisy 4-view
  kicks the fit rendered 3.7 % of the silhouette area outside the silhouettes, against
  the true mesh's 2.4 % noise floor, and missed only what the noise removes. Rim
  vertices that project outside an observed silhouette are pulled back (one-sided, a
  smooth rim weight and a 2-pixel Cauchy weight so that small hand patches do not
  chatter). Noisy 4-view overlap 6.22 / 6.07 / 4.64 % -> 5.13 / 4.86 / 3.54 %
  (jumping jacks / kick / crossed arms), joint errors 3.9 / 5.5 / 5.2 -> 3.1 / 4.1 /
  3.7 mm; clean 8-view jumping jacks 2.96 -> 2.52 %, 3.2 -> 2.6 mm. Weights 10 and
  100 were within 0.3 % overlap of 30; 100 and more doubled the iterations.
- **16 candidate vertices per target** (was 32, fewer at small sigma, see
  :func:`candidate_count`): at large sigma 32 candidates smear the assignment over
  the far side of limbs (CMU clip 8.1 -> 6.1 mm) and cost twice the E-step.

Failure handling: a frame without usable targets keeps the previous shape and pose
(``no-targets``); non-finite values, a final energy above ``energy_jump`` times the
first iteration's or a bone length changing by more than ``bone_jump`` flag it
``diverged``, and with ``retry`` it is fitted again from the previous frame with
:func:`conservative` settings (``retried`` when that succeeds; otherwise the previous
fit is kept).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from perfcap.errors import InputError
from perfcap.rotations import axial, exp_so3, kabsch, log_so3, skew
from perfcap.silhouette import outside_residuals
from perfcap.skeleton import CHILDREN, N_JOINTS, PART_JOINTS

METHODS = ("huang2013", "cagniart2010", "articulated_icp")
STATUSES = ("ok", "no-targets", "diverged", "retried")
ENERGY_TERMS = ("data", "rigidity", "bone", "length", "silhouette", "total")


def _skeleton_edges() -> np.ndarray:
    """Joint pairs ``(E, 2)`` fixed relative to each other: within each rigid part, every
    pair among the part's joint and its children (a bone for a one-child part; for pelvis
    and neck also hip-hip, neck-hip, shoulder-shoulder, head-shoulder)."""
    edges = []
    for part in PART_JOINTS:
        members = (part, *CHILDREN[part])
        edges += [(a, b) for i, a in enumerate(members) for b in members[i + 1 :]]
    return np.array(edges, dtype=np.int64)


SKELETON_EDGES = _skeleton_edges()

#: Parts with several children (pelvis, neck) and their children. The pelvis joint lies
#: almost on the line between the hips, so the distances of :data:`SKELETON_EDGES` barely
#: see it move forward or back: :func:`anchor_residual` holds it in its children's frame.
ANCHORED_PARTS = tuple(
    (part, np.array(CHILDREN[part], dtype=np.int64))
    for part in PART_JOINTS
    if len(CHILDREN[part]) > 1
)


def skeleton_edge_lengths(joints: np.ndarray) -> np.ndarray:
    """Lengths ``(E,)`` in metres of :data:`SKELETON_EDGES` for ``(15, 3)`` joints."""
    return np.linalg.norm(joints[SKELETON_EDGES[:, 0]] - joints[SKELETON_EDGES[:, 1]], axis=1)


@dataclass(frozen=True)
class TrackOptions:
    """Parameters of the tracker (see config/README.md, section ``track``).

    The defaults differ from the paper's formulation (:meth:`paper`) where
    ``benchmarks/bench_track.py`` measured a clear gain on every clean and noisy
    synthetic sequence (see the module docstring for the numbers and reasons):
    point-to-plane-dominated data (``tangential_weight``), a rigid skeleton
    (``lambda_l``), a stronger bone binding (``lambda_b``), a stiff start
    (``stiffness_start``) and constant-velocity starts (``velocity``).

    Attributes
    ----------
    method : str
        One of :data:`METHODS`.
    lambda_d, lambda_r, lambda_b : float
        Weights of the data, rigidity and bone-binding terms (the paper: 10, 1, 1;
        default 3, 1, 10). Each term is a weighted mean; the data mean is rescaled by
        ``3 / (1 + 2 tangential_weight)`` so that it keeps the size of a point-to-point
        mean square whatever the metric.
    joint_rigidity : float
        Weight of the rigidity residuals of neighbouring patches on different parts
        (across a joint), relative to the others; 1 is the paper's, default 0.3.
        ``huang2013`` only: ``cagniart2010`` has no skeleton to hold a joint together.
    lambda_l : float
        Weight of the skeleton term: the squared changes, in square metres, of the
        distances between the joints of each rigid part (the bones, and for pelvis and
        neck also hip-hip, neck-hip, shoulder-shoulder and head-shoulder) from the
        reference, plus the squared :func:`anchor_residual` of pelvis and neck, divided by
        the number of distances. 0 is the paper's free joints; default 100.
    tangential_weight : float
        ``mu`` of the data metric ``A = mu I + (1 - mu) m m^T`` (``m`` the target
        normal): 1 is the paper's point-to-point distance, default 0.1.
    max_iterations : int
        EM iterations per frame.
    convergence : float
        Stop when no patch centre moves more than this fraction of the mean edge.
    plateau : float
        Also stop when the total energy fell by less than this fraction over the last
        :data:`PLATEAU_WINDOW` iterations (after the stiff start): a few patches can
        chatter by a tenth of an edge per iteration at an unchanged energy, and would
        otherwise run the frame to ``max_iterations``. 0 turns it off.
    sigma_init : float
        Initial sigma of the E-step, in mean edges.
    sigma_min : float
        Floor of sigma, in mean edges (targets are only as precise as the hull).
    sigma_decay : float
        sigma never falls faster than this factor per iteration (0: the plain EM
        update).
    outlier_weight : float
        Constant weight of the outlier class against ``exp(-d^2 / 2 sigma^2)``.
    normal_gate : float
        Minimum dot product between a target's normal and a candidate's.
    min_weight : float
        Assignments with a smaller posterior are dropped from the M-step.
    neighbours : int
        Most nearest predicted vertices examined per target in the E-step (fewer at
        small sigma, see :func:`candidate_count`).
    damping : float
        Levenberg-Marquardt damping, relative to the diagonal of the normal matrix.
    stiffness_start, stiffness_decay : float
        Rigidity weight multiplier of the first iteration and its decay per
        iteration, down to 1 (1: off; default 16 and 0.5, i.e. 5 stiff iterations).
        A stiff start moves patches together first and keeps the EM from locking onto
        wrong correspondences under large motions.
    velocity : float
        Start each frame from the previous fit moved on by this fraction of the last
        frame's motion (``TrackState.prior``, :func:`predict_state`); 0 is the paper's
        warm start. Default 1 (constant velocity).
    bone_jump : float
        A relative change of any bone length beyond this flags the frame as diverged.
    energy_jump : float
        A final energy above this multiple of the first iteration's flags the frame as
        diverged.
    retry : bool
        Retry a diverged frame from the previous fit with conservative settings.
    recover : bool
        Register a lost frame again from its own hull and silhouettes (pose only, the
        model's shape; :mod:`perfcap.recovery`) and go on from there (status
        ``reregistered``). Done by the track stage, not by :func:`track_frame`.
    recover_limbs : bool
        Look for a limb the fit lost (a punch or kick faster than the tracker followed)
        where the silhouettes show foreground the fit leaves unexplained, and fit the
        frame again from it (:func:`perfcap.recovery.recover_limbs`, status
        ``limb-recovered``). Done by the track stage, not by :func:`track_frame`.
    lambda_s : float
        Weight of the silhouette term (``huang2013`` only, :mod:`perfcap.silhouette`):
        the mean, over the rim vertices of every view, of the squared distance in metres
        by which a vertex projects outside the observed silhouette. 0 is the paper's
        hull-only data.
    lambda_u : float
        Weight of the uncovered-contour pull (``huang2013``, with the silhouette term):
        observed contour that the fit leaves uncovered pulls the fit's outline out to it
        (:func:`perfcap.silhouette.uncovered_residuals`), a mean over contour pixels.
    silhouette_px : float
        Pixel scale of the silhouette term's Cauchy weight
        (:func:`perfcap.silhouette.outside_residuals`).
    refine_iterations : int
        Passes of the free-form refinement of each fitted surface toward the frame's
        silhouettes (``huang2013``, :func:`refine_output`; 0: none). The patch
        transforms and joints are the tracker's; only the surface written to the fit
        is refined, and the next frame starts from the tracker's own surface.
    refine_smoothness : float
        Laplacian smoothness of the refinement's displacement, relative to the data.
    consistent_silhouettes : bool
        Refine toward the silhouettes without the pixels the frame's visual hull does
        not explain (:func:`perfcap.silhouette.hull_consistent`: a blob or shadow one
        camera alone sees); the fit itself sees them as observed.
    """

    method: str = "huang2013"
    lambda_d: float = 3.0
    lambda_r: float = 1.0
    joint_rigidity: float = 0.3
    lambda_b: float = 10.0
    lambda_l: float = 100.0
    tangential_weight: float = 0.1
    max_iterations: int = 30
    convergence: float = 0.07
    plateau: float = 0.003
    sigma_init: float = 4.0
    sigma_min: float = 0.3
    sigma_decay: float = 0.0
    outlier_weight: float = 0.01
    normal_gate: float = 0.5
    min_weight: float = 1e-4
    neighbours: int = 16
    damping: float = 1e-3
    stiffness_start: float = 16.0
    stiffness_decay: float = 0.5
    velocity: float = 1.0
    bone_jump: float = 0.2
    energy_jump: float = 10.0
    retry: bool = True
    recover: bool = True
    recover_limbs: bool = True
    lambda_s: float = 30.0
    lambda_u: float = 0.0
    silhouette_px: float = 2.0
    refine_iterations: int = 2
    refine_smoothness: float = 4.0
    consistent_silhouettes: bool = True

    @classmethod
    def paper(cls, **changes) -> TrackOptions:
        """The published formulation: point-to-point data, free joints, the paper's
        weights (10, 1, 1), warm start from the previous fit, no stiffness schedule."""
        base = {
            "lambda_d": 10.0,
            "lambda_b": 1.0,
            "lambda_l": 0.0,
            "tangential_weight": 1.0,
            "stiffness_start": 1.0,
            "velocity": 0.0,
            "lambda_s": 0.0,
            "refine_iterations": 0,
            "joint_rigidity": 1.0,
        }
        return cls(**{**base, **changes})

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(
                f"track.method: unknown method {self.method!r} (expected {', '.join(METHODS)})"
            )
        for name in (
            "lambda_d",
            "lambda_r",
            "joint_rigidity",
            "lambda_b",
            "lambda_l",
            "outlier_weight",
            "damping",
            "velocity",
            "lambda_s",
            "lambda_u",
            "plateau",
        ):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise InputError(f"track.{name}: must be finite and >= 0")
        if self.max_iterations < 1:
            raise InputError("track.max_iterations: must be at least 1")
        if not (self.bone_jump > 0 and self.energy_jump > 0):
            raise InputError("track.bone_jump and track.energy_jump: must be > 0")
        if not 0.0 <= self.tangential_weight <= 1.0:
            raise InputError("track.tangential_weight: must be in [0, 1]")
        if not self.silhouette_px > 0:
            raise InputError("track.silhouette_px: must be > 0")
        if self.refine_iterations < 0:
            raise InputError("track.refine_iterations: must be >= 0")
        if not (np.isfinite(self.refine_smoothness) and self.refine_smoothness > 0):
            raise InputError("track.refine_smoothness: must be finite and > 0")
        if self.stiffness_start < 1.0 or not 0.0 <= self.stiffness_decay <= 1.0:
            raise InputError("track.stiffness_start >= 1 and 0 <= track.stiffness_decay <= 1")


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
    prior : TrackState or None
        The fit of the frame before, when known: with it, :func:`predict_state`
        extrapolates the motion (constant velocity) to start the next frame.
    """

    R: np.ndarray
    t: np.ndarray
    joints: np.ndarray
    prior: TrackState | None = None

    def copy(self) -> TrackState:
        return TrackState(self.R.copy(), self.t.copy(), self.joints.copy(), self.prior)

    def without_prior(self) -> TrackState:
        """The same unknowns with no history (what a fit stores as its ``prior``)."""
        return TrackState(self.R, self.t, self.joints)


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
        ``ok``, ``no-targets``, ``diverged``, ``retried`` (diverged, then recovered by
        the conservative retry) or, set by the track stage, ``reregistered`` (lost, then
        registered again: :mod:`perfcap.recovery`).
    timings : dict of str to float
        Seconds in the E-step, assembly and solve (and ``refine``, by
        :func:`refine_output`).
    tracked_vertices : (V, 3) float, metres, optional
        The patches' own blended surface when ``vertices`` was refined toward the
        silhouettes (:func:`refine_output`); None otherwise (they are ``vertices``).
    """

    state: TrackState
    vertices: np.ndarray
    energy: dict[str, np.ndarray]
    iterations: int
    seconds: float
    status: str
    timings: dict[str, float] = field(default_factory=dict)
    tracked_vertices: np.ndarray | None = None

    @property
    def surface(self) -> np.ndarray:
        """The tracker's own surface, ``(V, 3)`` metres: what the next frame starts from."""
        return self.vertices if self.tracked_vertices is None else self.tracked_vertices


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
    pair_across : (P,) bool
        Pairs whose patches lie on different body parts (across a joint).
    bone_a, bone_b : (Np,) int
        Joint and bone child of each patch.
    gamma, kappa : (Np,) float
        Bone binding: position along the bone and weight.
    beta0 : (Np, 3) float, metres
        Offset from the patch centre to its foot on the bone, reference pose.
    part_adjacency : (15, 15) bool
        Parts that touch (indexed by joint).
    mean_edge : float, metres
    rest_edges : (E,) float, metres
        Reference lengths of :data:`SKELETON_EDGES`.
    rest_joints : (15, 3) float, metres
    faces : (F, 3) int
        The model's triangles (for renderings).
    winding : int
        :func:`perfcap.hull.winding` of the faces (0: not closed).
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
    pair_across: np.ndarray
    bone_a: np.ndarray
    bone_b: np.ndarray
    gamma: np.ndarray
    kappa: np.ndarray
    beta0: np.ndarray
    part_adjacency: np.ndarray
    mean_edge: float
    rest_edges: np.ndarray = field(default_factory=lambda: np.zeros(len(SKELETON_EDGES)))
    rest_joints: np.ndarray = field(default_factory=lambda: np.zeros((N_JOINTS, 3)))
    faces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.int64))
    winding: int = 0

    @property
    def n_patches(self) -> int:
        return len(self.centres)

    @cached_property
    def layout(self) -> SystemLayout:
        """Sparsity pattern of the normal matrix (computed once per model)."""
        return system_layout(self.n_patches, self.pairs, self.bone_a, self.bone_b)

    @cached_property
    def smoothness(self):
        """The surface refinement's smoothness matrix (:func:`refine_output`), made once
        per model: :func:`perfcap.refinement.smoothness_matrix` of the faces."""
        from perfcap.refinement import smoothness_matrix

        return smoothness_matrix(len(self.vertices), self.faces)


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
    from perfcap.hull import vertex_normals, winding

    adjacency = model.patch_adjacency.tocoo()
    upper = adjacency.row < adjacency.col
    pairs = np.column_stack([adjacency.row[upper], adjacency.col[upper]]).astype(np.int64)
    blend = model.blend_weights.tocoo()
    rows, cols, vals = blend.row.astype(np.int64), blend.col.astype(np.int64), blend.data
    patch = np.asarray(model.vertex_patch, dtype=np.int64)
    moments = rigidity_moments(model.vertices, model.patch_centres, patch, pairs, rows, cols, vals)
    patch_part = np.asarray(model.patch_joint, dtype=np.int64)
    # The model's 10x10 part adjacency, re-indexed by joint for direct lookups.
    parts = np.asarray(PART_JOINTS)
    adjacency15 = np.zeros((N_JOINTS, N_JOINTS), dtype=bool)
    adjacency15[np.ix_(parts, parts)] = model.part_adjacency
    return PatchModel(
        vertices=np.asarray(model.vertices, dtype=np.float64),
        normals=vertex_normals(model.vertices, model.faces),
        patch=patch,
        centres=np.asarray(model.patch_centres, dtype=np.float64),
        patch_part=patch_part,
        blend_rows=rows,
        blend_cols=cols,
        blend_vals=vals,
        pairs=pairs,
        pair_moments=moments,
        pair_across=patch_part[pairs[:, 0]] != patch_part[pairs[:, 1]],
        bone_a=np.asarray(model.patch_joint, dtype=np.int64),
        bone_b=np.asarray(model.patch_child, dtype=np.int64),
        gamma=np.asarray(model.gamma, dtype=np.float64),
        kappa=np.asarray(model.kappa, dtype=np.float64),
        beta0=np.asarray(model.beta0, dtype=np.float64),
        part_adjacency=adjacency15,
        mean_edge=float(model.mean_edge),
        faces=np.asarray(model.faces, dtype=np.int64),
        rest_edges=skeleton_edge_lengths(np.asarray(model.joints, dtype=np.float64)),
        rest_joints=np.asarray(model.joints, dtype=np.float64),
        winding=winding(model.vertices, model.faces),
    )


def predict_state(pm: PatchModel, state: TrackState, fraction: float = 1.0) -> TrackState:
    """Extrapolate each patch's rigid motion from ``state.prior`` to ``state`` one frame on.

    Patch k's pose is ``T_k = (R_k, p_k)`` with ``p_k = c_k + t_k`` (its centre). The
    motion of the last frame, ``D_k = T_k T_k'^-1`` (``'`` = prior), is applied once more,
    scaled to ``fraction`` of its angle and translation: a patch turning about a joint
    keeps turning about it, which a linear extrapolation of ``t`` alone would not do.
    Joints move on linearly by the same fraction.

    Parameters
    ----------
    pm : PatchModel
    state : TrackState
        The last fit, with its ``prior``; without one it is returned unchanged.
    fraction : float
        1 for constant velocity, 0 for a plain warm start.

    Returns
    -------
    TrackState
        Without a prior (the extrapolation is a starting point, not a fit).
    """
    prior = state.prior
    if prior is None or fraction == 0.0:
        return state.without_prior().copy()
    p1, p0 = pm.centres + state.t, pm.centres + prior.t
    D = state.R @ np.transpose(prior.R, (0, 2, 1))
    w = fraction * log_so3(D)
    Dw = exp_so3(w)
    # Translation of the scaled motion: p0 -> p1 becomes p1 -> Dw p1 + fraction * (p1 - D p0)
    # (exact for fraction 1; a proportional screw otherwise).
    p = np.einsum("kab,kb->ka", Dw, p1) + fraction * (p1 - np.einsum("kab,kb->ka", D, p0))
    joints = state.joints + fraction * (state.joints - prior.joints)
    return TrackState(Dw @ state.R, p - pm.centres, joints)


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


def partitioned_targets(partition: dict[str, np.ndarray]) -> Targets:
    """The kept targets of a partition result (:func:`perfcap.partition.partition_frame`
    or :func:`perfcap.partition.load_targets`), near-joint ones flagged."""
    from perfcap.partition import GROUP_JOINT

    keep = np.asarray(partition["keep"], dtype=bool)
    return Targets(
        np.asarray(partition["points"], np.float64)[keep].reshape(-1, 3),
        np.asarray(partition["normals"], np.float64)[keep].reshape(-1, 3),
        np.asarray(partition["part"], np.int64)[keep],
        np.asarray(partition["group"])[keep] == GROUP_JOINT,
    )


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
    pm: PatchModel,
    state: TrackState,
    targets: Targets,
    sigma: float,
    opts: TrackOptions,
    predictions: tuple[np.ndarray, np.ndarray] | None = None,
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
    predictions : (positions, normals), optional
        :func:`own_predictions` of ``state`` if already computed.

    Returns
    -------
    Assignments
    """
    positions, normals = own_predictions(pm, state) if predictions is None else predictions
    n, V = len(targets), len(positions)
    k = min(opts.neighbours, candidate_count(sigma, pm.mean_edge), V)
    dist, idx = cKDTree(positions).query(targets.points, k=k, distance_upper_bound=3.0 * sigma)
    dist, idx = dist.reshape(n, k), idx.reshape(n, k)
    ok = idx < V
    idx = np.where(ok, idx, 0)
    # Gathers of single coordinates (contiguous rows of the transposed normals) are ~4x
    # faster than one gather of (n, k, 3) vectors.
    nT, tn = np.ascontiguousarray(normals.T), targets.normals
    agree = nT[0][idx] * tn[:, :1] + nT[1][idx] * tn[:, 1:2] + nT[2][idx] * tn[:, 2:]
    ok &= agree > opts.normal_gate
    patch = pm.patch[idx]
    # The flat [near_joint, target part, patch part] table; part -1 (any patch) reads
    # row 0, and the (part < 0) term overrides it.
    tables = np.stack(allowed_parts(pm.part_adjacency)).ravel()
    row = (targets.near_joint.astype(np.intp) * N_JOINTS + np.maximum(targets.part, 0)) * N_JOINTS
    ok &= tables[row[:, None] + pm.patch_part[patch]] | (targets.part < 0)[:, None]
    first = first_per_row(np.where(ok, patch, -1))
    rows = np.nonzero(first)[0]
    dist, idx, patch = dist[first], idx[first], patch[first]
    w = np.exp(-0.5 * (dist / sigma) ** 2)
    total = np.bincount(rows, w, minlength=n) + opts.outlier_weight
    c = w / total[rows]
    keep = c > opts.min_weight
    return Assignments(rows[keep], patch[keep], idx[keep], c[keep])


def candidate_count(sigma: float, mean_edge: float) -> int:
    """Neighbours to examine per target: twice the vertices expected within 3 sigma.

    A vertex stands for about ``0.87 e^2`` of surface (equilateral triangles of side
    ``e``), so a disc of radius ``3 sigma`` holds ``pi 9 sigma^2 / (0.87 e^2)`` of them;
    twice that covers the other side of thin limbs. At least 8.
    """
    expected = np.pi * 9.0 * sigma**2 / (0.87 * mean_edge**2)
    return max(8, int(np.ceil(2.0 * expected)))


def first_per_row(labels: np.ndarray) -> np.ndarray:
    """Mask of the first occurrence of each non-negative label in each row.

    The k-d tree returns a target's neighbours sorted by distance, so the first
    neighbour of each patch in a row is that patch's nearest vertex ``v_ik``.

    Parameters
    ----------
    labels : (n, k) int
        -1 for entries to ignore.

    Returns
    -------
    (n, k) bool
    """
    n, k = labels.shape
    if k == 0:
        return np.zeros((n, 0), dtype=bool)
    order = np.argsort(labels, axis=1, kind="stable")
    ordered = np.take_along_axis(labels, order, axis=1)
    first_sorted = np.ones((n, k), dtype=bool)
    first_sorted[:, 1:] = ordered[:, 1:] != ordered[:, :-1]
    first_sorted &= ordered >= 0
    out = np.zeros((n, k), dtype=bool)
    np.put_along_axis(out, order, first_sorted, axis=1)
    return out


# --- M-step: normal equations ------------------------------------------------------------


def group_sum(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Sums of the rows of ``values`` grouped by ``index``.

    One sparse product instead of a bincount per column.

    Parameters
    ----------
    index : (m,) int
        Group of each row, ``0 <= index < n``.
    values : (m, ...) float
    n : int

    Returns
    -------
    (n, ...) float
    """
    m = len(index)
    # Row-major (a copy of data_moments' column-major moments): the product then runs
    # over contiguous rows, 3x faster than over strided ones.
    flat = np.ascontiguousarray(values).reshape(m, -1)
    S = sp.csr_matrix((np.ones(m), (index, np.arange(m))), shape=(n, m))
    return np.asarray(S @ flat).reshape((n, *values.shape[1:]))


@dataclass(frozen=True)
class SystemLayout:
    """The fixed sparsity pattern of the normal matrix and where every block entry lands.

    The unknowns are per patch ``[w, dt]`` (patch k at ``6k``), then the joints
    (joint j at ``6 Np + 3j``). The blocks, in the order :meth:`matrix` takes them: patch
    diagonal ``(Np, 6, 6)``, pair ``(k, l)`` and ``(l, k)`` ``(P, 6, 6)`` each,
    patch-joint ``(Np, 2, 6, 3)`` (joint ``a`` then ``b``) and its transpose
    ``(Np, 2, 3, 6)``, and the dense joint block ``(45, 45)``. Building the CSC
    structure once saves a sort of ~10^5 triplets per iteration.

    Attributes
    ----------
    n : int
        Unknowns.
    indptr, indices : (n + 1,), (nnz,) int
        CSC structure.
    position : (L,) int
        Index in the CSC data of each entry of the concatenated, raveled blocks.
    """

    n: int
    indptr: np.ndarray
    indices: np.ndarray
    position: np.ndarray

    def matrix(self, blocks: list[np.ndarray]) -> sp.csc_matrix:
        """Sum the blocks (in the documented order) into the ``(n, n)`` CSC matrix."""
        values = np.concatenate([np.ravel(b) for b in blocks])
        data = np.bincount(self.position, values, minlength=len(self.indices))
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


def system_layout(
    n_patches: int, pairs: np.ndarray, bone_a: np.ndarray, bone_b: np.ndarray
) -> SystemLayout:
    """The :class:`SystemLayout` of a patch model.

    Parameters
    ----------
    n_patches : int
    pairs : (P, 2) int
        Neighbouring patches.
    bone_a, bone_b : (Np,) int
        Joints of each patch's bone.

    Returns
    -------
    SystemLayout
    """
    Np = n_patches
    n = 6 * Np + 3 * N_JOINTS
    rows, cols = [], []

    def blocks(r0: np.ndarray, c0: np.ndarray, a: int, b: int) -> None:
        shape = (len(r0), a, b)
        r = np.broadcast_to(r0[:, None, None] + np.arange(a)[None, :, None], shape)
        c = np.broadcast_to(c0[:, None, None] + np.arange(b)[None, None, :], shape)
        rows.append(r.ravel())
        cols.append(c.ravel())

    kp = 6 * np.arange(Np)
    blocks(kp, kp, 6, 6)
    blocks(6 * pairs[:, 0], 6 * pairs[:, 1], 6, 6)
    blocks(6 * pairs[:, 1], 6 * pairs[:, 0], 6, 6)
    joint_cols = (6 * Np + 3 * np.stack([bone_a, bone_b], axis=1)).ravel()
    blocks(np.repeat(kp, 2), joint_cols, 6, 3)
    blocks(joint_cols, np.repeat(kp, 2), 3, 6)
    blocks(np.array([6 * Np]), np.array([6 * Np]), 3 * N_JOINTS, 3 * N_JOINTS)
    key = np.concatenate(cols).astype(np.int64) * n + np.concatenate(rows)
    unique, position = np.unique(key, return_inverse=True)
    counts = np.bincount(unique // n, minlength=n)
    indptr = np.concatenate([[0], np.cumsum(counts)])
    return SystemLayout(n, indptr, unique % n, position)


def _trace_eye(D: np.ndarray) -> np.ndarray:
    """``tr(D) I`` for a stack of 3x3 matrices."""
    return np.trace(D, axis1=-2, axis2=-1)[..., None, None] * np.eye(3)


def data_metric(normals: np.ndarray, tangential_weight: float) -> np.ndarray:
    """Metric ``A = mu I + (1 - mu) m m^T`` of the data residuals, ``(n, 3, 3)``.

    ``mu = 1`` is the paper's point-to-point distance; smaller values weigh the part of
    a residual along the target normal ``m`` fully and its tangential part by ``mu``.
    """
    m = np.asarray(normals, dtype=np.float64)
    mu = float(tangential_weight)
    return mu * np.eye(3) + (1.0 - mu) * m[:, :, None] * m[:, None, :]


_UPPER6 = np.triu_indices(6)
_UPPER3 = np.triu_indices(3)


def _symmetric(upper: np.ndarray, size: int) -> np.ndarray:
    """Symmetric ``(n, size, size)`` matrices from their upper triangles ``(n, m)``."""
    iu = np.triu_indices(size)
    out = np.zeros((len(upper), size, size))
    out[:, iu[0], iu[1]] = upper
    out[:, iu[1], iu[0]] = upper
    return out


def data_moments(
    d: np.ndarray, r: np.ndarray, normals: np.ndarray, weight: np.ndarray, mu: float
) -> np.ndarray:
    """Per-assignment terms whose sums over a patch give its data block and gradient.

    A residual ``r = x - y`` of the prediction ``x = R (v0 - c) + c + t`` has the
    Jacobian ``J = [-[d]x | I]`` in the patch's ``[w, dt]`` (``d = x - c - t``), and
    ``J^T A J = mu [[|d|^2 I - d d^T, [d]x], [-[d]x, I]] + (1 - mu) u u^T`` with
    ``u = J^T m = [d x m, m]``: the sums of ``u u^T``, ``d d^T``, ``d`` and 1 suffice
    (upper triangles only).

    Parameters
    ----------
    d, r, normals : (n, 3) float
        Rotated offsets and residuals (metres), target unit normals.
    weight : (n,) float
        Posteriors ``c``.
    mu : float
        Tangential weight of :func:`data_metric`.

    Returns
    -------
    (n, 37) float
        Columns: upper triangle of ``c (1 - mu) u u^T`` (21), of ``c mu d d^T`` (6),
        ``c mu d`` (3), ``c mu`` (1), ``c J^T A r`` (6).
    """
    # Built column by column in a (37, n) array whose rows are contiguous (4x faster than
    # gathering the products across an (n, 37) one), returned as its (n, 37) view.
    n = len(d)
    dT, rT, mT = np.asarray(d).T, np.asarray(r).T, np.asarray(normals).T
    u = np.empty((6, n))
    u[0] = dT[1] * mT[2] - dT[2] * mT[1]
    u[1] = dT[2] * mT[0] - dT[0] * mT[2]
    u[2] = dT[0] * mT[1] - dT[1] * mT[0]
    u[3:] = mT
    along = np.einsum("an,an->n", mT, rT)
    dxr = np.empty((3, n))
    dxr[0] = dT[1] * rT[2] - dT[2] * rT[1]
    dxr[1] = dT[2] * rT[0] - dT[0] * rT[2]
    dxr[2] = dT[0] * rT[1] - dT[1] * rT[0]
    cm = weight * mu
    cp = weight * (1.0 - mu)
    out = np.empty((37, n))
    cu = u * cp
    np.multiply(cu[_UPPER6[0]], u[_UPPER6[1]], out=out[:21])
    cd = dT * cm
    np.multiply(cd[_UPPER3[0]], dT[_UPPER3[1]], out=out[21:27])
    out[27:30] = cd
    out[30] = cm
    along_p = cp * along
    out[31:34] = cm * dxr + along_p * u[:3]
    out[34:37] = cm * rT + along_p * u[3:]
    return out.T


def data_blocks_from_moments(sums: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Patch blocks ``(Np, 6, 6)`` and gradients ``(Np, 6)`` from summed moments."""
    blocks = _symmetric(sums[:, :21], 6)
    Mdd = _symmetric(sums[:, 21:27], 3)
    Md, Mc = sums[:, 27:30], sums[:, 30]
    S = skew(Md)
    blocks[:, :3, :3] += _trace_eye(Mdd) - Mdd
    blocks[:, :3, 3:] += S
    blocks[:, 3:, :3] -= S
    blocks[:, 3:, 3:] += Mc[:, None, None] * np.eye(3)
    return blocks, sums[:, 31:37]


def data_residuals(r: np.ndarray, normals: np.ndarray, mu: float) -> np.ndarray:
    """``r^T A r`` (square metres) of residuals ``(n, 3)`` under :func:`data_metric`."""
    along = np.einsum("na,na->n", r, normals) ** 2
    return along + mu * (np.einsum("na,na->n", r, r) - along)


def rigidity_blocks(pm: PatchModel, state: TrackState) -> tuple[np.ndarray, ...]:
    """Gauss-Newton blocks of the rigidity term from the per-pair moments.

    For pair (k, l) the residuals ``x_k(v) - x_l(v)`` over ``P_k u P_l`` with weights
    ``w`` have, with ``D = R M R^T`` and ``a = R S``, the blocks below (the moments are
    those of :func:`rigidity_moments`; the sums over vertices never need the vertices).

    Returns
    -------
    Hkk, Hll, Hkl : (P, 6, 6) float
        ``J_k^T J_k``, ``J_l^T J_l`` and ``J_k^T J_l`` (unnormalised).
    gk, gl : (P, 6) float
        ``J_k^T r`` and ``J_l^T r``.
    e : (P,) float
        Sum of the weighted squared residuals of each pair, square metres.
    """
    mo = pm.pair_moments
    k, l_ = pm.pairs[:, 0], pm.pairs[:, 1]
    Rk, Rl = state.R[k], state.R[l_]
    RkT, RlT = np.transpose(Rk, (0, 2, 1)), np.transpose(Rl, (0, 2, 1))
    ak = np.einsum("pab,pb->pa", Rk, mo["Sk"])
    al = np.einsum("pab,pb->pa", Rl, mo["Sl"])
    Dkk = Rk @ mo["Mkk"] @ RkT
    Dll = Rl @ mo["Mll"] @ RlT
    Dkl = Rk @ mo["Mkl"] @ RlT
    W = mo["W"]
    delta = (pm.centres[k] + state.t[k]) - (pm.centres[l_] + state.t[l_])
    tr = np.trace
    e = (
        tr(Dkk, axis1=1, axis2=2)
        + tr(Dll, axis1=1, axis2=2)
        + W * np.einsum("pa,pa->p", delta, delta)
        - 2 * tr(Dkl, axis1=1, axis2=2)
        + 2 * np.einsum("pa,pa->p", ak - al, delta)
    )
    I3 = np.eye(3)
    P = len(k)

    def own_block(a: np.ndarray, D: np.ndarray) -> np.ndarray:
        out = np.empty((P, 6, 6))
        out[:, :3, :3] = _trace_eye(D) - D
        out[:, :3, 3:] = skew(a)
        out[:, 3:, :3] = -skew(a)
        out[:, 3:, 3:] = W[:, None, None] * I3
        return out

    # Cross block J_k^T J_l (ALGORITHM.md): rot-rot -(tr(Dkl) I - Dkl^T).
    Hkl = np.empty((P, 6, 6))
    Hkl[:, :3, :3] = -(_trace_eye(Dkl) - np.transpose(Dkl, (0, 2, 1)))
    Hkl[:, :3, 3:] = -skew(ak)
    Hkl[:, 3:, :3] = skew(al)
    Hkl[:, 3:, 3:] = -W[:, None, None] * I3
    cross = axial(Dkl)
    sum_r = ak - al + W[:, None] * delta
    gk = np.concatenate([-cross + np.cross(ak, delta), sum_r], axis=1)
    gl = -np.concatenate([-cross + np.cross(al, delta), sum_r], axis=1)
    return own_block(ak, Dkk), own_block(al, Dll), Hkl, gk, gl, e


def anchor_residual(
    joints: np.ndarray, rest_joints: np.ndarray, part: int, children: np.ndarray
) -> np.ndarray:
    """Where a multi-child part's joint is, in its children's frame, against the rest.

    ``r = (J_p - m) - R (J0_p - m0)``, ``m`` the children's centroid and ``R`` the Kabsch
    rotation of their rest offsets onto the current ones: zero whenever the part's joints
    form the reference shape, whatever its rigid motion (``|r|`` is invariant).

    Parameters
    ----------
    joints : (..., 15, 3) float, metres
        One skeleton or a stack of them.
    rest_joints : (15, 3) float, metres
    part : int
    children : (k,) int

    Returns
    -------
    (..., 3) float, metres
    """
    kids, rest_kids = joints[..., children, :], rest_joints[children]
    m, m0 = kids.mean(axis=-2), rest_kids.mean(axis=0)
    R = kabsch(rest_kids - m0, kids - m[..., None, :])
    return (joints[..., part, :] - m) - np.einsum("...ab,b->...a", R, rest_joints[part] - m0)


def anchor_jacobian(
    joints: np.ndarray, rest_joints: np.ndarray, part: int, children: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`anchor_residual`, its Jacobian by central differences and the joints it uses.

    The rotation depends on the children, so the Jacobian is taken numerically: the
    ``6 k`` displaced skeletons are solved as one stack of 3-point Kabsch problems.

    Returns
    -------
    r : (3,) float, metres
    J : (3, 3 k) float
        Derivative with respect to the coordinates of ``members`` (row-major).
    members : (k,) int
        ``part`` then ``children``.
    """
    members = np.concatenate([[part], children])
    r = anchor_residual(joints, rest_joints, part, children)
    h = 1e-6
    n = 3 * len(members)
    steps = np.zeros((n, N_JOINTS, 3))
    steps[np.arange(n), np.repeat(members, 3), np.tile(np.arange(3), len(members))] = h
    plus = anchor_residual(joints + steps, rest_joints, part, children)
    minus = anchor_residual(joints - steps, rest_joints, part, children)
    return r, ((plus - minus) / (2 * h)).T, members


def normal_equations(
    pm: PatchModel,
    state: TrackState,
    targets: Targets,
    assign: Assignments,
    opts: TrackOptions,
    bone_term: bool,
    silhouette: tuple | None = None,
) -> tuple[sp.csc_matrix, np.ndarray, dict[str, float]]:
    """Gauss-Newton normal equations ``H delta = -g`` of the linearised energy.

    Unknowns: per patch ``[w (3), dt (3)]`` (patch k at ``6k``), then the 15 joints
    (``6 Np + 3 j``). Each term is a weighted mean (see the module docstring); the
    energy is ``sum_terms lambda * mean``, and ``H = J^T W J``, ``g = J^T W r`` with
    the same weights (so ``E ~ E0 + 2 g^T delta + delta^T H delta``).

    Parameters
    ----------
    silhouette : tuple, optional
        ``(vertex, offset, direction, weight, rim_weight)`` of
        :func:`perfcap.silhouette.outside_residuals`; weighted by ``opts.lambda_s``.

    Returns
    -------
    H : (n, n) scipy.sparse.csc_matrix
    g : (n,) float
        Gradient ``J^T W r``.
    energy : dict of str to float
        Unweighted means ``data``, ``rigidity``, ``bone``, ``length``, ``silhouette``
        (square metres) and the weighted ``total``.
    """
    Np = pm.n_patches
    nj = 3 * N_JOINTS
    diag = np.zeros((Np, 6, 6))
    pair = np.zeros((len(pm.pairs), 6, 6))
    pj = np.zeros((Np, 2, 6, 3))
    jj = np.zeros((N_JOINTS, 3, N_JOINTS, 3))
    gp = np.zeros((Np, 6))
    gj = np.zeros((N_JOINTS, 3))
    energy = {"data": 0.0, "rigidity": 0.0, "bone": 0.0, "length": 0.0, "silhouette": 0.0}

    if len(pm.pairs) and opts.lambda_r > 0:
        Hkk, Hll, Hkl, gk, gl, e = rigidity_blocks(pm, state)
        # Soft across joints only where the bone and skeleton terms hold them together.
        across = opts.joint_rigidity if bone_term else 1.0
        w = np.where(pm.pair_across, across, 1.0)
        W = max(float(np.sum(w * pm.pair_moments["W"])), 1e-300)
        scale = opts.lambda_r / W
        energy["rigidity"] = float(np.sum(w * e) / W)
        ends = np.concatenate(pm.pairs.T)
        ww = np.concatenate([w, w])[:, None]
        diag += scale * group_sum(ends, np.concatenate([Hkk, Hll]) * ww[:, :, None], Np)
        pair += scale * Hkl * w[:, None, None]
        gp += scale * group_sum(ends, np.concatenate([gk, gl]) * ww, Np)

    # Every vertex as its own patch predicts it: the data and silhouette residuals' x.
    positions = own_predictions(pm, state)[0]
    if len(assign) and opts.lambda_d > 0:
        c = assign.weight
        x = positions[assign.vertex]
        d = x - pm.centres[assign.patch] - state.t[assign.patch]
        r = x - targets.points[assign.target]
        m = targets.normals[assign.target]
        mu = opts.tangential_weight
        # r^T A r has 1 + 2 mu effective dimensions: rescaled to 3, the mean keeps the
        # size of the paper's point-to-point term, and lambda_d its meaning.
        norm = 3.0 / ((1.0 + 2.0 * mu) * c.sum())
        scale = opts.lambda_d * norm
        energy["data"] = float(norm * np.sum(c * data_residuals(r, m, mu)))
        # Sum per patch first: thousands of assignments share a few hundred blocks.
        sums = group_sum(assign.patch, data_moments(d, r, m, c, mu), Np)
        blocks, grad = data_blocks_from_moments(sums)
        diag += scale * blocks
        gp += scale * grad

    if silhouette is not None and silhouette[4] > 0 and opts.lambda_s > 0:
        vertex, offset, direction, weight, rim_weight = silhouette
        if len(vertex):
            patch = pm.patch[vertex]
            d = positions[vertex] - pm.centres[patch] - state.t[patch]
            # A pure point-to-plane residual along the image-space descent direction.
            r = offset[:, None] * direction
            sums = group_sum(patch, data_moments(d, r, direction, weight, 0.0), Np)
            blocks, grad = data_blocks_from_moments(sums)
            scale = opts.lambda_s / rim_weight
            diag += scale * blocks
            gp += scale * grad
            energy["silhouette"] = float(np.sum(weight * offset**2) / rim_weight)

    if bone_term and opts.lambda_b > 0:
        kap, gam = pm.kappa, pm.gamma
        ja, jb = pm.bone_a, pm.bone_b
        b = np.einsum("kab,kb->ka", state.R, pm.beta0)
        r = (
            b
            + pm.centres
            + state.t
            - gam[:, None] * state.joints[ja]
            - (1 - gam)[:, None] * state.joints[jb]
        )
        w = opts.lambda_b * kap / kap.sum()
        energy["bone"] = float(np.sum(kap * np.einsum("ka,ka->k", r, r)) / kap.sum())
        # J = [-[b]x | I | -gamma I | -(1 - gamma) I] in [w, dt, J_a, J_b].
        Jp = np.concatenate([-skew(b), np.broadcast_to(np.eye(3), (Np, 3, 3))], axis=2)
        JpT = np.transpose(Jp, (0, 2, 1))
        diag += w[:, None, None] * (JpT @ Jp)
        gp += w[:, None] * np.einsum("kia,ki->ka", Jp, r)
        coef = np.stack([-gam, -(1 - gam)], axis=1)  # (Np, 2)
        pj += (w[:, None] * coef)[:, :, None, None] * JpT[:, None]
        joint = np.stack([ja, jb], axis=1)
        pairs_w = w[:, None, None] * coef[:, :, None] * coef[:, None, :]  # (Np, 2, 2)
        cell = joint[:, :, None] * N_JOINTS + joint[:, None, :]
        scalar = np.bincount(cell.ravel(), pairs_w.ravel(), minlength=N_JOINTS**2)
        jj += scalar.reshape(N_JOINTS, 1, N_JOINTS, 1) * np.eye(3)[None, :, None, :]
        pull = (w[:, None] * coef)[:, :, None] * r[:, None]  # (Np, 2, 3)
        gj += group_sum(joint.ravel(), pull.reshape(-1, 3), N_JOINTS)

    # Skeleton rigidity: each part carries its joint and its children's joints rigidly,
    # so their distances keep their reference values.
    if bone_term and opts.lambda_l > 0:
        ei, ej = SKELETON_EDGES[:, 0], SKELETON_EDGES[:, 1]
        dv = state.joints[ei] - state.joints[ej]
        length = np.linalg.norm(dv, axis=1)
        u = dv / np.maximum(length, 1e-12)[:, None]
        r = length - pm.rest_edges
        w = opts.lambda_l / len(ei)
        energy["length"] = float(np.mean(r**2))
        uu = w * u[:, :, None] * u[:, None, :]
        np.add.at(jj, (ei, slice(None), ei), uu)
        np.add.at(jj, (ej, slice(None), ej), uu)
        np.add.at(jj, (ei, slice(None), ej), -uu)
        np.add.at(jj, (ej, slice(None), ei), -uu)
        np.add.at(gj, ei, w * r[:, None] * u)
        np.add.at(gj, ej, -w * r[:, None] * u)
        # Multi-child parts: each joint held in its children's frame, same weight.
        for part, children in ANCHORED_PARTS:
            ra, Ja, members = anchor_jacobian(state.joints, pm.rest_joints, part, children)
            k = len(members)
            block = (w * Ja.T @ Ja).reshape(k, 3, k, 3)
            jj[np.ix_(members, range(3), members, range(3))] += block
            gj[members] += (w * Ja.T @ ra).reshape(k, 3)
            energy["length"] += float(ra @ ra) / len(ei)

    energy["total"] = (
        opts.lambda_d * energy["data"]
        + opts.lambda_r * energy["rigidity"]
        + opts.lambda_s * energy["silhouette"]
        + (opts.lambda_b * energy["bone"] + opts.lambda_l * energy["length"] if bone_term else 0.0)
    )
    H = pm.layout.matrix(
        [
            diag,
            pair,
            np.transpose(pair, (0, 2, 1)),
            pj,
            np.transpose(pj, (0, 1, 3, 2)),
            jj.reshape(nj, nj),
        ]
    )
    return H, np.concatenate([gp.ravel(), gj.ravel()]), energy


def solve_step(H, g: np.ndarray, damping: float) -> np.ndarray:
    """Solve the damped normal equations ``(H + mu diag(H) + eps I) delta = -g``.

    ``H`` is sparse (the patch adjacency pattern plus the joint blocks) and symmetric
    positive definite once damped, so SuperLU runs in symmetric mode (minimum degree
    on ``H``'s own pattern, diagonal pivots): 3x faster than its default
    column ordering with partial pivoting, and a dense Cholesky would be slower still.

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
    import scipy.sparse.linalg as spla

    diag = H.diagonal()
    eps = 1e-12 * max(float(diag.max(initial=0.0)), 1e-12)
    A = (H + sp.diags(damping * diag + eps)).tocsc()
    lu = spla.splu(
        A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
    )
    return lu.solve(-g)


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


def _sigma_after(
    pm: PatchModel, state: TrackState, targets: Targets, assign: Assignments, mu: float = 1.0
) -> float:
    """sigma from the weighted residuals of the current assignments (EM update).

    With the data metric of :func:`data_metric` a residual has ``1 + 2 mu`` effective
    dimensions (3 for point-to-point).
    """
    x = own_predictions(pm, state)[0][assign.vertex]
    r = x - targets.points[assign.target]
    d2 = data_residuals(r, targets.normals[assign.target], mu)
    return float(np.sqrt(np.sum(assign.weight * d2) / ((1.0 + 2.0 * mu) * assign.weight.sum())))


def fit_frame(
    pm: PatchModel,
    targets: Targets,
    init: TrackState,
    opts: TrackOptions,
    fields: Sequence | None = None,
) -> FitResult:
    """EM registration of the patch model to one frame's targets.

    Parameters
    ----------
    pm : PatchModel
    targets : Targets
        Kept targets (``part = -1`` for unrestricted matching).
    init : TrackState
        Warm start: the previous frame's fit.
    opts : TrackOptions
    fields : sequence of perfcap.silhouette.DistanceField, optional
        The frame's observed silhouettes, for the silhouette term (``huang2013``).

    Returns
    -------
    FitResult
    """
    start = time.perf_counter()
    bone_term = opts.method == "huang2013"
    e = pm.mean_edge
    targets = usable_targets(targets)
    history: dict[str, list[float]] = {k: [] for k in ENERGY_TERMS}
    history["sigma"] = []
    timings = {"e_step": 0.0, "silhouette": 0.0, "assembly": 0.0, "solve": 0.0}
    use_silhouettes = bone_term and bool(fields) and opts.lambda_s > 0
    if len(targets) == 0:
        return _result(pm, init.without_prior(), history, 0, start, "no-targets", timings)
    state = predict_state(pm, init, opts.velocity)
    sigma = opts.sigma_init * e
    iterations = 0
    pairs = None  # the uncovered-contour term's pairs, found every UNCOVERED_EVERY iterations
    soft: list[float] = []  # total energies of the iterations after the stiff start
    for it in range(opts.max_iterations):
        t0 = time.perf_counter()
        stiff = max(opts.stiffness_start * opts.stiffness_decay**it, 1.0)
        it_opts = replace(opts, lambda_r=opts.lambda_r * stiff) if stiff > 1.0 else opts
        predictions = own_predictions(pm, state)
        assign = e_step(pm, state, targets, sigma, opts, predictions)
        if it == 0 and len(assign) == 0 and init.prior is not None:
            # The extrapolated start sees no target: fall back to the previous fit.
            state = init.without_prior().copy()
            predictions = own_predictions(pm, state)
            assign = e_step(pm, state, targets, sigma, opts, predictions)
        t1 = time.perf_counter()
        timings["e_step"] += t1 - t0
        if len(assign) == 0:
            break
        silhouette = None
        if use_silhouettes:
            silhouette = outside_residuals(fields, *predictions, scale_px=opts.silhouette_px)
            if opts.lambda_u > 0 and len(pm.faces):
                reuse = pairs if it % UNCOVERED_EVERY else None
                silhouette, pairs = _with_uncovered(
                    pm, fields, predictions, silhouette, opts, reuse
                )
        t15 = time.perf_counter()
        timings["silhouette"] += t15 - t1
        H, g, energy = normal_equations(pm, state, targets, assign, it_opts, bone_term, silhouette)
        t2 = time.perf_counter()
        delta = solve_step(H, g, opts.damping)
        t3 = time.perf_counter()
        timings["assembly"] += t2 - t15
        timings["solve"] += t3 - t2
        previous_t = state.t
        state = apply_step(state, delta)
        iterations += 1
        for key in ENERGY_TERMS:
            history[key].append(energy[key])
        history["sigma"].append(sigma)
        sigma = max(
            _sigma_after(pm, state, targets, assign, opts.tangential_weight),
            opts.sigma_min * e,
            opts.sigma_decay * sigma,
        )
        if not np.all(np.isfinite(state.t)):
            break
        if stiff <= 1.0 and np.abs(state.t - previous_t).max() < opts.convergence * e:
            break
        if stiff <= 1.0:
            soft.append(energy["total"])
        if opts.plateau > 0 and len(soft) > PLATEAU_WINDOW:
            window = soft[-PLATEAU_WINDOW - 1 :]
            if window[0] - min(window[1:]) < opts.plateau * abs(window[0]):
                break
    if iterations == 0:
        return _result(pm, init.without_prior(), history, 0, start, "no-targets", timings)
    if not bone_term:
        state.joints = joints_from_patches(pm, state, init.joints)
    total = np.asarray(history["total"])
    exploded = not np.all(np.isfinite(total)) or total[-1] > opts.energy_jump * total[0]
    status = "ok" if is_plausible(init, state, opts) and not exploded else "diverged"
    state.prior = init.without_prior() if status == "ok" else None
    return _result(pm, state, history, iterations, start, status, timings)


#: Iterations over which :attr:`TrackOptions.plateau` compares the energy.
PLATEAU_WINDOW = 3


#: The uncovered-contour term pairs contour pixels up to this fraction of the median
#: silhouette size (pixels of its box's larger side) from the fit's outline.
UNCOVERED_GATE = 0.15


#: Iterations between two renderings of the uncovered-contour term (the pairs found
#: are kept, their residuals updated, in between). Measured with 3 on 30 frames of
#: jumping jacks and the CMU clip: joint error 2.6-2.9 -> 5.0-5.2 mm (stale pairs pull
#: outlines past their contour), so the pairs are found again every iteration.
UNCOVERED_EVERY = 1


def _with_uncovered(pm, fields, predictions, silhouette, opts, pairs):
    """The silhouette residuals with the uncovered-contour pull added.

    Observed contour that the fit leaves uncovered pulls the fit's outline out to it
    (:func:`perfcap.silhouette.uncovered_pairs`, :func:`~perfcap.silhouette.paired_residuals`),
    a mean over the contour pixels weighted ``lambda_u`` (rescaled here so that the
    outside term's normaliser, the rim weight, divides both alike). ``pairs`` are the
    pairs to reuse, or None to find them again (a rendering per view).

    Returns
    -------
    silhouette : tuple
        As :func:`perfcap.silhouette.outside_residuals` returns it.
    pairs : tuple
        The pairs used.
    """
    from perfcap.silhouette import paired_residuals, uncovered_pairs

    vertex, offset, direction, weight, rim_weight = silhouette
    cameras = [f.camera for f in fields]
    contours = [f.contour for f in fields]
    if pairs is None:
        sizes = [max(np.ptp(c[:, 0]), np.ptp(c[:, 1])) if len(c) else 0.0 for c in contours]
        gate = UNCOVERED_GATE * float(np.median(sizes))
        pairs = uncovered_pairs(cameras, contours, *predictions, pm.faces, gate, pm.winding)
    v2, s2, m2, w2 = paired_residuals(cameras, *pairs, predictions[0], opts.silhouette_px)
    n_contour = sum(len(c) for c in contours)
    if len(v2) == 0 or rim_weight <= 0:
        return silhouette, pairs
    scale = (opts.lambda_u / opts.lambda_s) * rim_weight / max(n_contour, 1)
    merged = (
        np.concatenate([vertex, v2]),
        np.concatenate([offset, s2]),
        np.concatenate([direction, m2]),
        np.concatenate([weight, scale * w2]),
        rim_weight,
    )
    return merged, pairs


def usable_targets(targets: Targets) -> Targets:
    """The targets with finite coordinates and a finite, non-zero normal (renormalised)."""
    norm = np.linalg.norm(targets.normals, axis=1)
    ok = np.all(np.isfinite(targets.points), axis=1) & np.isfinite(norm) & (norm > 1e-12)
    if np.all(ok) and np.allclose(norm, 1.0):
        return targets
    return Targets(
        targets.points[ok],
        targets.normals[ok] / norm[ok, None],
        targets.part[ok],
        targets.near_joint[ok],
    )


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
        velocity=0.0,
        retry=False,
    )


def track_frame(
    pm: PatchModel,
    targets: Targets,
    init: TrackState,
    opts: TrackOptions,
    fields: Sequence | None = None,
) -> FitResult:
    """Track one frame, retrying a diverged fit conservatively when configured.

    A frame whose retry diverges too keeps the previous shape and pose, with status
    ``diverged``; a frame without targets keeps them with status ``no-targets``.
    ``fields`` are the silhouettes' distance fields (:func:`fit_frame`).
    """
    result = fit_frame(pm, targets, init, opts, fields)
    if result.status != "diverged":
        return result
    if opts.retry:
        second = fit_frame(pm, targets, init, conservative(opts), fields)
        if second.status == "ok":
            second.status = "retried"
            second.seconds += result.seconds
            second.iterations += result.iterations
            return second
    kept = _result(
        pm,
        init.without_prior(),
        {k: list(v) for k, v in result.energy.items()},
        0,
        0.0,
        "diverged",
        {},
    )
    kept.iterations = result.iterations + (second.iterations if opts.retry else 0)
    kept.seconds = result.seconds + (second.seconds if opts.retry else 0.0)
    kept.timings = dict(result.timings)
    return kept


def refinement_fields(
    cameras: Sequence, masks: Sequence, hull, fields: Sequence | None, opts: TrackOptions
) -> Sequence | None:
    """The silhouettes :func:`refine_output` refines toward: ``fields``, or with
    ``opts.consistent_silhouettes`` those of the silhouettes without what the frame's
    hull does not explain (:func:`perfcap.silhouette.consistent_fields`).

    Parameters
    ----------
    cameras : sequence of perfcap.cameras.Camera
    masks : sequence of (H, W) bool or None
    hull : perfcap.hull.HullResult or None
        The frame's hull, as :func:`perfcap.hull.carve_hull` made it (closed and wound
        outward, so only its camera-facing triangles are drawn).
    fields : sequence of perfcap.silhouette.DistanceField or None
        The frame's distance fields (None: no refinement reads any).
    opts : TrackOptions

    Returns
    -------
    sequence of perfcap.silhouette.DistanceField or None
    """
    refines = opts.method == "huang2013" and opts.refine_iterations > 0
    wanted = fields and refines and opts.consistent_silhouettes
    if not (wanted and hull is not None and len(hull.faces)):
        return fields
    from perfcap.silhouette import consistent_fields

    return consistent_fields(cameras, masks, hull.vertices, hull.faces, hull.voxel_size, 1)


def refine_output(
    result: FitResult, pm: PatchModel, fields: Sequence | None, opts: TrackOptions
) -> FitResult:
    """A fit whose surface is refined toward the frame's silhouettes.

    The patches are rigid pieces blended by the skinning, so the tracked surface takes a
    pose only as well as the model's shape and skinning allow (a registered shape
    slightly off, a shoulder when the arm is raised, clothes). A few passes of
    :func:`perfcap.refinement.refine_surface` (``opts.refine_iterations``, Laplacian
    smoothness ``opts.refine_smoothness``, Cauchy scale ``opts.silhouette_px``) move the
    surface onto the silhouettes; the state (patch transforms, joints) stays the
    tracker's, and so does :attr:`FitResult.surface`, which the next frame starts from.

    Parameters
    ----------
    result : FitResult
    pm : PatchModel
        The model fitted: its faces, their winding and the refinement's smoothness
        matrix (made once per model).
    fields : sequence of perfcap.silhouette.DistanceField or None
        The frame's silhouettes (none: the fit is returned as it is).
    opts : TrackOptions
        Only ``huang2013`` refines; the baselines keep their own surfaces.

    Returns
    -------
    FitResult
        With ``vertices`` refined and ``tracked_vertices`` the tracker's, and the
        seconds of the refinement in ``timings["refine"]``.
    """
    if opts.method != "huang2013" or opts.refine_iterations == 0 or not fields:
        return result
    from perfcap.refinement import refine_surface

    start = time.perf_counter()
    surface = refine_surface(
        result.vertices,
        pm.faces,
        fields,
        opts.refine_iterations,
        opts.refine_smoothness,
        opts.silhouette_px,
        sign=pm.winding,
        smooth=pm.smoothness,
    )
    timings = {**result.timings, "refine": time.perf_counter() - start}
    return replace(result, vertices=surface, tracked_vertices=result.vertices, timings=timings)
