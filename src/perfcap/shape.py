"""The built-in body's shape space: MakeHuman macro shape, proportions and stature.

A :class:`Shape` gives, through :func:`shaped_body`, a rest-pose body (tracking or full
mesh, 15 joints, skinning weights) in the conventions of :mod:`perfcap.body` (metres,
+Z up, feet on z = 0, pelvis on the z axis, facing -Y). Three groups of parameters act
one after the other:

1. **Macro shape**, blended as MakeHuman blends its macro targets (data from the CC0
   MakeHuman assets, built into ``assets/shape_space.npz`` by
   ``scripts/build_body_asset.py``). ``gender`` in [0, 1] (0 female, 1 male), ``muscle``
   and ``weight`` in [0, 1] (0.5 average; MakeHuman's weight slider shows 50-150 %) and
   the three race proportions (summing to 1, default equal) weight the targets::

       race-gender target  <race>-<gender>-young:              race * g
       universal target    universal-<gender>-young-<m>-<w>:   g * mu_m * omega_w

   with ``g = gender`` for male targets and ``1 - gender`` for female ones, and the
   three-way slider weights ``mu_max = max(0, 2 muscle - 1)``,
   ``mu_min = max(0, 1 - 2 muscle)``, ``mu_average = 1 - mu_min - mu_max`` (``omega``
   likewise from ``weight``). Joints move with the targets. The age is MakeHuman's
   young adult (25 years); the result is moved so that its lowest vertex is at z = 0 and
   its pelvis at x = y = 0.
2. **Proportions**: eight length scales (1 = MakeHuman's proportions), left and right
   alike. Each scales one bone of the skeleton (``torso`` pelvis -> neck, ``head``
   the neck and head isotropically about the neck joint, ``shoulders`` neck ->
   shoulder, ``hips`` pelvis -> hip, ``upper_arm``, ``forearm``, ``thigh``, ``shin``);
   joints follow by forward kinematics from the pelvis. The surface follows by blending,
   with the skinning weights, one affine map per joint: its translation and a stretch
   along the bone that the joint drives (hands, feet and the shoulder and hip joints
   only move). Limbs therefore lengthen without thickening, and the blend zones at the
   joints stay smooth.
3. **Stature**: the whole body is scaled about its floor point so that its standing
   height (crown to soles, rest pose) is ``stature`` metres (``None`` keeps the height
   that the first two steps give).

At run time only numpy is needed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from functools import lru_cache
from importlib import resources

import numpy as np

from perfcap.body import Body, load_body
from perfcap.errors import InputError
from perfcap.skeleton import JOINT_NAMES, N_JOINTS, PARENTS, parts_from_weights

RACES: tuple[str, ...] = ("african", "asian", "caucasian")
"""Race proportions of :attr:`Shape.race`, in this order."""

SEGMENTS: dict[str, tuple[str, str]] = {
    "torso": ("pelvis", "neck"),
    "head": ("neck", "head"),
    "shoulders": ("neck", "shoulder"),
    "hips": ("pelvis", "hip"),
    "upper_arm": ("shoulder", "elbow"),
    "forearm": ("elbow", "wrist"),
    "thigh": ("hip", "knee"),
    "shin": ("knee", "ankle"),
}
"""Length scales of :class:`Shape`: the bone (parent -> child joint) each one scales."""

PARAMETER_RANGES: dict[str, tuple[float, float]] = {
    "gender": (0.0, 1.0),
    "muscle": (0.0, 1.0),
    "weight": (0.0, 1.0),
    "stature": (1.2, 2.2),
    **{name: (0.7, 1.3) for name in SEGMENTS},
}
"""Accepted range of every numeric parameter (stature in metres, the rest unit-free)."""

HELPERS: tuple[str, ...] = ("skirt", "hair")
"""Helper meshes that can dress a synthetic subject (see :func:`helper_mesh`)."""

HELPER_NEIGHBOURS = 8
"""Body vertices whose skinning weights a helper vertex blends (inverse distance)."""


@dataclass(frozen=True)
class Shape:
    """Parameters of the shape space (module docstring).

    Attributes
    ----------
    gender, muscle, weight : float
        MakeHuman macro sliders in [0, 1]; 0.5 is average (gender 0 female, 1 male).
    stature : float or None, metres
        Standing height; None keeps the height of the macro shape and proportions.
    torso, head, shoulders, hips, upper_arm, forearm, thigh, shin : float
        Length scales of :data:`SEGMENTS`, 1 = MakeHuman's proportions.
    race : (3,) float
        Proportions of :data:`RACES`, summing to 1.
    """

    gender: float = 0.5
    muscle: float = 0.5
    weight: float = 0.5
    stature: float | None = None
    torso: float = 1.0
    head: float = 1.0
    shoulders: float = 1.0
    hips: float = 1.0
    upper_arm: float = 1.0
    forearm: float = 1.0
    thigh: float = 1.0
    shin: float = 1.0
    race: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)

    def __post_init__(self) -> None:
        for name, (low, high) in PARAMETER_RANGES.items():
            value = getattr(self, name)
            if name == "stature" and value is None:
                continue
            if not isinstance(value, (int, float, np.floating, np.integer)) or not (
                low <= float(value) <= high
            ):
                raise InputError(f"shape: {name}={value!r} must be a number in [{low}, {high}]")
            object.__setattr__(self, name, float(value))
        race = tuple(float(r) for r in np.asarray(self.race, dtype=np.float64).ravel())
        if len(race) != len(RACES) or min(race) < 0 or not math.isclose(sum(race), 1.0):
            raise InputError(
                f"shape: race={self.race!r} must be {len(RACES)} non-negative proportions "
                f"({', '.join(RACES)}) summing to 1"
            )
        object.__setattr__(self, "race", race)

    @classmethod
    def from_dict(cls, values: dict) -> Shape:
        """A shape from a mapping of parameter names (unknown names are an error)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise InputError(
                f"shape: unknown parameter {unknown[0]!r}; valid: {', '.join(sorted(known))}"
            )
        return cls(**values)

    def to_dict(self) -> dict:
        """JSON-ready parameters (``race`` as a list)."""
        out = asdict(self)
        out["race"] = list(self.race)
        return out

    def replace(self, **changes) -> Shape:
        """A copy with some parameters changed."""
        return Shape.from_dict({**asdict(self), **changes})


# --------------------------------------------------------------------------- the asset


@lru_cache(maxsize=1)
def _space() -> dict[str, np.ndarray]:
    """Arrays of ``shape_space.npz``, read once per process (read-only)."""
    path = resources.files("perfcap").joinpath("assets", "shape_space.npz")
    with path.open("rb") as fh, np.load(fh, allow_pickle=False) as npz:
        arrays = {name: npz[name] for name in npz.files}
    for a in arrays.values():
        a.setflags(write=False)
    return arrays


def target_names() -> tuple[str, ...]:
    """Names of the macro targets, in the order of :func:`target_coefficients`."""
    return tuple(str(n) for n in _space()["target_names"])


def _level_weights(value: float) -> dict[str, float]:
    """MakeHuman's three-way slider weights (min, average, max) of a value in [0, 1]."""
    high = max(0.0, 2.0 * value - 1.0)
    low = max(0.0, 1.0 - 2.0 * value)
    return {"min": low, "average": 1.0 - low - high, "max": high}


def target_coefficients(shape: Shape) -> np.ndarray:
    """Weight of every macro target for a shape (module docstring).

    Returns
    -------
    (T,) float64
        In the order of :func:`target_names`.
    """
    gender = {"male": shape.gender, "female": 1.0 - shape.gender}
    race = dict(zip(RACES, shape.race, strict=True))
    muscle, weight = _level_weights(shape.muscle), _level_weights(shape.weight)
    out = []
    for name in target_names():
        parts = name.split("-")
        if parts[0] == "universal":
            # universal-<gender>-young-<m>muscle-<w>weight
            m = parts[3].removesuffix("muscle")
            w = parts[4].removesuffix("weight")
            out.append(gender[parts[1]] * muscle[m] * weight[w])
        else:
            out.append(race[parts[0]] * gender[parts[1]])
    return np.asarray(out)


def macro_shape(shape: Shape, index: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Body vertices and joints of the macro shape, unshifted.

    Parameters
    ----------
    shape : Shape
    index : (n,) int, optional
        Full-mesh vertices to compute (default all 13380).

    Returns
    -------
    vertices : (n, 3) float64, metres
        World axes of the asset (+Z up), before the floor shift.
    joints : (15, 3) float64, metres
    """
    space = _space()
    c = target_coefficients(shape)
    if index is None:
        base, targets = space["base_vertices"], space["target_vertices"]
    else:
        base, targets = _subspace(index.tobytes())
    vertices = base + np.tensordot(c, targets, axes=1)
    joints = space["base_joints"] + np.tensordot(c, space["target_joints"], axes=1)
    return vertices.astype(np.float64), joints.astype(np.float64)


@lru_cache(maxsize=4)
def _subspace(index_bytes: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Base vertices and targets of a vertex subset (keyed by the index's bytes), cached:
    the registration evaluates the same subset hundreds of times."""
    index = np.frombuffer(index_bytes, dtype=np.intp)
    space = _space()
    base = np.ascontiguousarray(space["base_vertices"][index], dtype=np.float64)
    targets = np.ascontiguousarray(space["target_vertices"][:, index], dtype=np.float64)
    return base, targets


# --------------------------------------------------------------------------- proportions


def _joint_index(name: str, side: str) -> int:
    """Canonical index of a joint name, with ``_l``/``_r`` for limb joints."""
    return JOINT_NAMES.index(name if name in JOINT_NAMES else f"{name}_{side}")


def _bone_scales(shape: Shape) -> np.ndarray:
    """Scale of the bone that ends at each joint, (15,) (1 for the root)."""
    scale = np.ones(N_JOINTS)
    for name, (_, child) in SEGMENTS.items():
        for side in ("l", "r"):
            scale[_joint_index(child, side)] = getattr(shape, name)
    return scale


#: The child whose bone a joint's affine map stretches, by joint name (others: none).
_STRETCHED: dict[str, str] = {
    "pelvis": "neck",
    "shoulder": "elbow",
    "elbow": "wrist",
    "hip": "knee",
    "knee": "ankle",
}


def segment_maps(joints: np.ndarray, shape: Shape) -> tuple[np.ndarray, np.ndarray]:
    """Scaled joints and the per-joint linear maps of the proportions step.

    Parameters
    ----------
    joints : (15, 3) float, metres
        Rest joints before scaling.
    shape : Shape

    Returns
    -------
    new_joints : (15, 3) float64, metres
        ``J'_c = J'_p + s_c (J_c - J_p)`` from the pelvis down.
    linear : (15, 3, 3) float64
        ``S_j``: a stretch by the driven bone's scale along that bone (module docstring),
        the head scale times the identity for neck and head, the identity otherwise.
    """
    joints = np.asarray(joints, dtype=np.float64)
    scale = _bone_scales(shape)
    new = joints.copy()
    for j in range(1, N_JOINTS):  # parents come first
        p = PARENTS[j]
        new[j] = new[p] + scale[j] * (joints[j] - joints[p])
    linear = np.broadcast_to(np.eye(3), (N_JOINTS, 3, 3)).copy()
    for j, name in enumerate(JOINT_NAMES):
        base, _, side = name.partition("_")
        if name in ("neck", "head"):
            linear[j] *= shape.head
        elif base in _STRETCHED:
            child = _joint_index(_STRETCHED[base], side)
            u = joints[child] - joints[j]
            u /= np.linalg.norm(u)
            linear[j] += (scale[child] - 1.0) * np.outer(u, u)
    return new, linear


def blend_maps(
    vertices: np.ndarray,
    weights: np.ndarray,
    joints: np.ndarray,
    new_joints: np.ndarray,
    linear: np.ndarray,
) -> np.ndarray:
    """``v' = sum_j w_vj (J'_j + S_j (v - J_j))``: per-joint affine maps blended per vertex.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    weights : (V, 15) float
        Skinning weights, rows summing to 1.
    joints, new_joints : (15, 3) float, metres
    linear : (15, 3, 3) float

    Returns
    -------
    (V, 3) float64, metres
    """
    offsets = new_joints - np.einsum("jab,jb->ja", linear, joints)
    A = np.concatenate([linear.reshape(N_JOINTS, 9), offsets], axis=1)
    blended = np.asarray(weights, dtype=np.float64) @ A
    return np.einsum("vab,vb->va", blended[:, :9].reshape(-1, 3, 3), vertices) + blended[:, 9:]


# --------------------------------------------------------------------------- bodies


def _place(vertices: np.ndarray, joints: np.ndarray, floor: float) -> np.ndarray:
    """Translation that puts ``floor`` at z = 0 and the pelvis at x = y = 0, (3,)."""
    return np.array([-joints[0, 0], -joints[0, 1], -floor])


@lru_cache(maxsize=1)
def _full_weights() -> np.ndarray:
    """The full mesh's skinning weights (float64, read-only, shared)."""
    weights = load_body("average", "full").weights
    weights.setflags(write=False)
    return weights


@lru_cache(maxsize=4)
def _subset_weights(index_bytes: bytes) -> np.ndarray:
    """Skinning weights of a vertex subset (keyed by the index's bytes), cached."""
    return _full_weights()[np.frombuffer(index_bytes, dtype=np.intp)]


#: Full-mesh vertices that can be a body's lowest or highest point (soles and crown),
#: so that a subset of the mesh is placed and scaled exactly like the whole.
EXTREME_CANDIDATES = 200


@lru_cache(maxsize=1)
def _extremes() -> np.ndarray:
    """Indices of the :data:`EXTREME_CANDIDATES` lowest and highest full-mesh vertices
    of the default body (the soles' and the crown's regions for every shape)."""
    z = load_body("average", "full").vertices[:, 2]
    order = np.argsort(z)
    return np.unique(np.concatenate([order[:EXTREME_CANDIDATES], order[-EXTREME_CANDIDATES:]]))


def _shaped(shape: Shape, extra=None, index: np.ndarray | None = None):
    """Shaped vertices (all, or the full-mesh ``index``) and joints, plus ``extra``
    points moved alike.

    ``extra`` is ``((n, 3) points, (n, 15) weights)`` in macro-shape coordinates (helper
    geometry); returns ``(vertices, joints, extra_points or None)``. With ``index``, the
    floor and the height come from the vertices that can be extreme (:func:`_extremes`).
    """
    weights = _full_weights()
    subset = None if index is None else np.concatenate([index, _extremes()]).astype(np.intp)
    vertices, joints = macro_shape(shape, subset)
    if subset is not None:
        weights = _subset_weights(subset.tobytes())
    shift = _place(vertices, joints, vertices[:, 2].min())
    vertices, joints = vertices + shift, joints + shift
    points = None if extra is None else extra[0] + shift
    new_joints, linear = segment_maps(joints, shape)
    vertices_s = blend_maps(vertices, weights, joints, new_joints, linear)
    if points is not None:
        points = blend_maps(points, extra[1], joints, new_joints, linear)
    shift = _place(vertices_s, new_joints, vertices_s[:, 2].min())
    vertices_s, new_joints = vertices_s + shift, new_joints + shift
    if points is not None:
        points = points + shift
    if shape.stature is not None:
        # The floor point under the pelvis is the origin now: scale about it.
        factor = shape.stature / vertices_s[:, 2].max()
        vertices_s, new_joints = vertices_s * factor, new_joints * factor
        if points is not None:
            points = points * factor
    if index is not None:
        vertices_s = vertices_s[: len(index)]
    return vertices_s, new_joints, points


def shaped_body(shape: Shape, resolution: str = "track") -> Body:
    """The rest-pose body of a shape.

    Parameters
    ----------
    shape : Shape
    resolution : {'track', 'full'}
        The ~5000-vertex tracking mesh or the full MakeHuman surface (same faces,
        weights and labels as :func:`perfcap.body.load_body`).

    Returns
    -------
    Body
        ``build`` is ``"shape"``.
    """
    template = _template(resolution)
    index = _space_track_index() if resolution == "track" else None
    vertices, joints, _ = _shaped(shape, index=index)
    return Body(
        vertices=vertices,
        faces=template.faces,
        weights=template.weights,
        labels=template.labels,
        joints=joints,
        build="shape",
        resolution=resolution,
    )


@lru_cache(maxsize=2)
def _template(resolution: str) -> Body:
    """Faces, weights and labels of a resolution (shared by every shape, read-only)."""
    body = load_body("average", resolution)
    for a in (body.faces, body.weights, body.labels):
        a.setflags(write=False)
    return body


def _space_track_index() -> np.ndarray:
    """Full-mesh index of each tracking-mesh vertex."""
    from perfcap.body import _asset

    return _asset()["track_index"].astype(np.int64)


def standing_height(body: Body) -> float:
    """Crown-to-sole height of a rest-pose body along +Z, metres."""
    return float(np.ptp(body.vertices[:, 2]))


def helper_weights(points: np.ndarray, body_vertices: np.ndarray, body_weights: np.ndarray):
    """Skinning weights of helper points from their nearest body vertices.

    Each point blends the weights of its :data:`HELPER_NEIGHBOURS` nearest body vertices
    by inverse distance, so a skirt between the legs follows both legs rather than
    jumping from one to the other at the midline.

    Parameters
    ----------
    points : (n, 3) float, metres
    body_vertices : (V, 3) float, metres
    body_weights : (V, 15) float

    Returns
    -------
    (n, 15) float64
        Rows summing to 1.
    """
    from scipy.spatial import cKDTree

    dist, index = cKDTree(body_vertices).query(points, k=HELPER_NEIGHBOURS)
    inv = 1.0 / np.maximum(dist, 1e-6)
    w = np.einsum("nk,nkj->nj", inv, np.asarray(body_weights)[index])
    return w / w.sum(axis=1, keepdims=True)


def helper_mesh(shape: Shape, name: str) -> Body:
    """A helper mesh (``skirt``, ``hair``) fitted to a shape, skinned like the body.

    The helper moves with the macro targets as MakeHuman moves it; its skinning weights
    come from :func:`helper_weights` on the macro shape, and the proportions and stature
    steps move it with the body.

    Returns
    -------
    Body
        An open surface (``labels`` from the weights); ``build`` is the helper's name.
    """
    if name not in HELPERS:
        raise InputError(f"unknown helper mesh {name!r}; valid: {', '.join(HELPERS)}")
    space = _space()
    c = target_coefficients(shape)
    points = space[f"{name}_vertices"] + np.tensordot(c, space[f"{name}_targets"], axes=1)
    vertices, _ = macro_shape(shape)
    weights = helper_weights(points, vertices, _full_weights())
    _, joints, moved = _shaped(shape, (points.astype(np.float64), weights))
    return Body(
        vertices=moved,
        faces=space[f"{name}_faces"].astype(np.int64),
        weights=weights,
        labels=parts_from_weights(weights),
        joints=joints,
        build=name,
        resolution="full",
    )
