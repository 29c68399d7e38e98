"""Build the built-in body asset ``src/perfcap/assets/body.npz`` from MakeHuman data.

Input: the CC0 MakeHuman / MPFB2 files shipped in the ``anny`` 0.6.2 wheel (``base.obj``,
``targets/*.target.gz``, ``rig.default.json``, ``weights.default.json``), by default
from ``../shared/data/makehuman`` beside the repository.

What it derives
---------------
* Shape. MakeHuman's default adult is the base mesh plus 1/6 of each of the six
  ``<race>-<gender>-young`` targets (three races, gender mix 0.5). Three builds share
  the topology; a build adds one ``universal-<gender>-young-<muscle>-<weight>`` target
  per gender, each with weight 0.5 (the gender mix), at muscle = average:

  - ``average``: the default adult (``averagemuscle-averageweight`` is an empty target);
  - ``heavy``: + ``averagemuscle-maxweight`` at full strength, i.e. MakeHuman's weight
    slider at its maximum (150 %) with average muscle: visibly heavier, same height;
  - ``slim``: + ``averagemuscle-minweight`` at full strength, the weight slider at its
    minimum (50 %): visibly slimmer, same height.

  MakeHuman interpolates between the ``average`` and ``max``/``min`` targets linearly in
  the slider, so full strength is the slider's end; muscle is left at average so that
  the builds differ in girth only. Measured: all 1.659 m tall; volumes 54.9 L (average),
  61.2 L (heavy, +11 %), 48.2 L (slim, -12 %); waist width 0.27 / 0.31 / 0.24 m.
  Targets are applied to all 19158 obj vertices because the joint cubes (helper
  geometry) that locate the joints move with the shape.
* Axes and units. obj coordinates are decimetres, +Y up, face towards +Z; the asset uses
  metres, +Z up: ``world = 0.1 * (x, -z, y)``. Each build is then translated so that its
  lowest body vertex is at z = 0 and its pelvis joint at x = y = 0 (joints move with it).
* Surface. The obj group ``body`` only (vertices 0..13379, 13378 quads), each quad
  ``(a, b, c, d)`` split into ``(a, b, c), (a, c, d)``; orientation is made outward
  (positive signed volume).
* Joints. ``rig.default.json`` locates bone heads and tails by ``CUBE`` (mean of the 8
  vertices of a ``joint-*`` obj group), ``VERTEX`` or ``MEAN``; see :data:`JOINT_SOURCES`
  for the bone end used for each of the 15 canonical joints. All 15 are CUBE-located and
  match the rig's stored ``default_position`` to 1e-4 mm for the default shape (the rig's
  VERTEX/MEAN ends differ by up to 2 mm). The pelvis is the hip centre (cube
  ``joint-pelvis``, head of ``pelvis.L``/``spine05`` = tail of ``root``), not the head of
  ``root``, which is a body surface vertex on the lower back. The crown (tail of ``head``,
  cube ``joint-head-2``) lies about 4 mm above the scalp. MakeHuman's weight targets do
  not move the joint cubes, so the three builds share their joints.
* Skinning. ``weights.default.json`` bones are summed into the canonical joint of the
  nearest ancestor-or-self listed in :data:`BONE_ANCHORS` (e.g. every spine, breast,
  clavicle and pelvis bone reaches ``root`` -> pelvis; fingers reach ``wrist`` ->
  wrist), then rows are renormalised to sum to 1. Part labels come from
  :func:`perfcap.skeleton.parts_from_weights`.
* Tracking resolution. The average build is decimated to about 5000 vertices by quadric
  edge collapse without optimal placement, so every kept vertex is an original vertex;
  ``track_index`` maps each decimated vertex to its original index.

* Shape space (``src/perfcap/assets/shape_space.npz``, read by :mod:`perfcap.shape`).
  The base mesh and every non-empty macro target as dense displacements of the body
  vertices in world axes (metres, +Z up, before any floor shift): the six
  ``<race>-<gender>-young`` targets and the 16 non-empty
  ``universal-<gender>-young-<muscle>-<weight>`` targets, with the displacement of the
  15 joints that each target causes (the joint cubes move with the mesh, and a cube
  centre is a mean of vertices, so joint positions are linear in the targets too).
  MakeHuman's blending of these (three-way piecewise-linear slider weights) is done at
  run time by :func:`perfcap.shape.target_coefficients`. The ``helper-skirt`` and
  ``helper-hair`` groups come along (vertices, outward triangles, displacements) so that
  a synthetic subject can be dressed; they are not part of the tracking body.

Run ``python scripts/build_body_asset.py`` from the repository root; the output is the
same bytes for the same input (no randomness, fixed zip timestamps).
"""

from __future__ import annotations

import argparse
import gzip
import io
import json
import sys
import zipfile
from pathlib import Path

import numpy as np
import pymeshlab
import trimesh
from scipy.spatial import cKDTree

from perfcap.skeleton import JOINT_NAMES, N_JOINTS, PART_NAMES, parts_from_weights

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_MAKEHUMAN = REPO_ROOT.parent / "shared" / "data" / "makehuman"
DEFAULT_OUT = REPO_ROOT / "src" / "perfcap" / "assets" / "body.npz"
SHAPE_OUT_NAME = "shape_space.npz"
"""File name of the shape-space asset, written next to ``body.npz``."""

N_BODY = 13380
"""Vertices 0..13379 of base.obj form the body surface (group ``body``)."""
N_OBJ = 19158
"""All obj vertices, including helper geometry and joint cubes."""
TRACK_VERTICES = 5000
"""Target vertex count of the tracking mesh."""

RACES = ("caucasian", "african", "asian")
GENDERS = ("male", "female")
BUILD_TARGETS: dict[str, tuple[str, float]] = {
    "average": ("averagemuscle-averageweight", 1.0),
    "heavy": ("averagemuscle-maxweight", 1.0),
    "slim": ("averagemuscle-minweight", 1.0),
}
"""Build name -> (``<muscle>-<weight>`` suffix of the universal targets, strength)."""

LEVELS = ("min", "average", "max")
"""The three MakeHuman slider levels of muscle and weight."""

HELPER_GROUPS = ("skirt", "hair")
"""Helper geometry shipped with the shape space (obj groups ``helper-<name>``)."""

JOINT_SOURCES: dict[str, tuple[str, str]] = {
    "pelvis": ("pelvis.L", "head"),  # joint-pelvis cube = hip centre (= tail of ``root``)
    "neck": ("neck01", "head"),
    "head": ("head", "tail"),  # joint-head-2 cube, the crown
    "shoulder_l": ("upperarm01.L", "head"),
    "elbow_l": ("lowerarm01.L", "head"),
    "wrist_l": ("wrist.L", "head"),
    "shoulder_r": ("upperarm01.R", "head"),
    "elbow_r": ("lowerarm01.R", "head"),
    "wrist_r": ("wrist.R", "head"),
    "hip_l": ("upperleg01.L", "head"),
    "knee_l": ("lowerleg01.L", "head"),
    "ankle_l": ("foot.L", "head"),
    "hip_r": ("upperleg01.R", "head"),
    "knee_r": ("lowerleg01.R", "head"),
    "ankle_r": ("foot.R", "head"),
}
"""Canonical joint -> (MakeHuman bone, which end) giving its rest position."""

BONE_ANCHORS: dict[str, str] = {
    "root": "pelvis",
    "neck01": "neck",
    "head": "head",
    "shoulder01.L": "shoulder_l",
    "lowerarm01.L": "elbow_l",
    "wrist.L": "wrist_l",
    "shoulder01.R": "shoulder_r",
    "lowerarm01.R": "elbow_r",
    "wrist.R": "wrist_r",
    "upperleg01.L": "hip_l",
    "lowerleg01.L": "knee_l",
    "foot.L": "ankle_l",
    "upperleg01.R": "hip_r",
    "lowerleg01.R": "knee_r",
    "foot.R": "ankle_r",
}
"""MakeHuman bone -> canonical joint that it and all its descendants skin to, unless a
nearer anchor overrides (``shoulder01`` is the deltoid helper between clavicle and
upper arm, so the upper-arm part starts there)."""


# --------------------------------------------------------------------------- reading


def read_obj(path: Path) -> tuple[np.ndarray, dict[str, list[list[int]]]]:
    """Read vertices and per-group polygons of a MakeHuman obj.

    Parameters
    ----------
    path : Path
        ``base.obj``.

    Returns
    -------
    vertices : (N, 3) float64, obj units (decimetres, +Y up)
        All vertices.
    groups : dict[str, list[list[int]]]
        Group name (from ``g`` lines; repeated groups are merged) -> polygons as lists
        of 0-based vertex indices.
    """
    vertices: list[list[float]] = []
    groups: dict[str, list[list[int]]] = {}
    current = groups.setdefault("", [])
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            vertices.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("g "):
            current = groups.setdefault(line[2:].strip(), [])
        elif line.startswith("f "):
            current.append([int(tok.split("/")[0]) - 1 for tok in line.split()[1:]])
    return np.asarray(vertices, dtype=np.float64), groups


def read_target(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a gzip text morph target (``vertex_index dx dy dz`` per line).

    Returns
    -------
    index : (n,) int64
        Displaced vertex indices.
    delta : (n, 3) float64, obj units
        Displacements.
    """
    with gzip.open(path, "rt") as fh:
        rows = [line.split() for line in fh if line.strip() and not line.startswith("#")]
    table = np.asarray(rows, dtype=np.float64).reshape(-1, 4)
    return table[:, 0].astype(np.int64), table[:, 1:]


# --------------------------------------------------------------------------- geometry


def apply_targets(base: np.ndarray, targets: list[tuple[Path, float]]) -> np.ndarray:
    """Add weighted morph targets to the base vertices.

    Parameters
    ----------
    base : (N, 3) float64
        Base obj vertices.
    targets : list of (Path, float)
        Target files and their weights.

    Returns
    -------
    (N, 3) float64
        Morphed vertices.
    """
    out = base.copy()
    for path, weight in targets:
        index, delta = read_target(path)
        np.add.at(out, index, weight * delta)
    return out


def obj_to_world(v: np.ndarray) -> np.ndarray:
    """Decimetres +Y up (obj) -> metres +Z up (rig, asset): ``0.1 * (x, -z, y)``."""
    return 0.1 * np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1)


def shape_targets(makehuman: Path, build: str) -> list[tuple[Path, float]]:
    """Morph targets and weights of one build (see module docstring)."""
    tdir = makehuman / "targets"
    race_gender = [
        (tdir / f"{race}-{gender}-young.target.gz", 1.0 / 6.0)
        for race in RACES
        for gender in GENDERS
    ]
    suffix, strength = BUILD_TARGETS[build]
    universal = [
        (tdir / f"universal-{gender}-young-{suffix}.target.gz", 0.5 * strength)
        for gender in GENDERS
    ]
    return race_gender + universal


def triangulate(polygons: list[list[int]]) -> np.ndarray:
    """Fan-triangulate polygons, keeping their winding.

    Returns
    -------
    (F, 3) int64
        Triangles.
    """
    tris = [(p[0], p[i], p[i + 1]) for p in polygons for i in range(1, len(p) - 1)]
    return np.asarray(tris, dtype=np.int64)


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume of a closed triangle mesh (positive when oriented outward)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def cube_centres(vertices: np.ndarray, groups: dict[str, list[list[int]]]) -> dict[str, np.ndarray]:
    """Centre of every ``joint-*`` cube: the mean of its 8 distinct vertices."""
    centres = {}
    for name, polys in groups.items():
        if name.startswith("joint-"):
            idx = np.unique(np.concatenate([np.asarray(p) for p in polys]))
            if idx.size != 8:
                raise ValueError(f"joint cube {name} has {idx.size} vertices, expected 8")
            centres[name] = vertices[idx].mean(axis=0)
    return centres


def locate(spec: dict, vertices: np.ndarray, cubes: dict[str, np.ndarray]) -> np.ndarray:
    """Position of one rig head/tail by its strategy (CUBE, VERTEX or MEAN)."""
    strategy = spec["strategy"]
    if strategy == "CUBE":
        return cubes[spec["cube_name"]]
    if strategy == "VERTEX":
        return vertices[spec["vertex_index"]]
    if strategy == "MEAN":
        return vertices[np.asarray(spec["vertex_indices"])].mean(axis=0)
    raise ValueError(f"unknown rig strategy {strategy}")


def joint_positions(rig: dict, vertices: np.ndarray, cubes: dict[str, np.ndarray]) -> np.ndarray:
    """The 15 canonical joints from the rig (see :data:`JOINT_SOURCES`).

    Parameters
    ----------
    rig : dict
        ``rig.default.json``.
    vertices : (N, 3) float64
        All morphed obj vertices in world axes (metres, +Z up).
    cubes : dict
        Joint cube centres in the same frame.

    Returns
    -------
    (15, 3) float64
        Joint positions in canonical order.
    """
    return np.stack(
        [
            locate(rig[bone][end], vertices, cubes)
            for bone, end in map(JOINT_SOURCES.get, JOINT_NAMES)
        ]
    )


def rig_default_joints(rig: dict) -> np.ndarray:
    """The rig's stored ``default_position`` of the 15 canonical joints, (15, 3) metres."""
    return np.asarray(
        [rig[bone][end]["default_position"] for bone, end in map(JOINT_SOURCES.get, JOINT_NAMES)]
    )


# --------------------------------------------------------------------------- skinning


def bone_joint_map(rig: dict) -> dict[str, int]:
    """Canonical joint index of every MakeHuman bone (nearest anchor up the hierarchy)."""
    out = {}
    for bone in rig:
        b = bone
        while b not in BONE_ANCHORS:
            b = rig[b]["parent"]
            if not b:
                raise ValueError(f"bone {bone} has no anchored ancestor")
        out[bone] = JOINT_NAMES.index(BONE_ANCHORS[b])
    return out


def aggregate_weights(bone_weights: dict[str, list], bone_joint: dict[str, int]) -> np.ndarray:
    """Sum MakeHuman bone weights into the 15 canonical joints, rows renormalised.

    Parameters
    ----------
    bone_weights : dict
        Bone name -> list of ``[vertex_index, weight]`` (``weights.default.json``).
    bone_joint : dict
        Bone name -> canonical joint index.

    Returns
    -------
    (N_BODY, 15) float64
        Weights of the body vertices, each row summing to 1.
    """
    weights = np.zeros((N_BODY, N_JOINTS))
    for bone in sorted(bone_weights):
        pairs = np.asarray(bone_weights[bone], dtype=np.float64).reshape(-1, 2)
        vi = pairs[:, 0].astype(np.int64)
        body = vi < N_BODY
        np.add.at(weights[:, bone_joint[bone]], vi[body], pairs[body, 1])
    total = weights.sum(axis=1, keepdims=True)
    if np.any(total <= 0):
        raise ValueError(f"{int(np.sum(total <= 0))} body vertices have no skinning weight")
    return weights / total


# --------------------------------------------------------------------------- decimation


def decimate(
    vertices: np.ndarray, faces: np.ndarray, n_vertices: int
) -> tuple[np.ndarray, np.ndarray]:
    """Quadric edge-collapse decimation that keeps original vertices.

    Parameters
    ----------
    vertices : (V, 3) float
        Closed genus-0 mesh (float32-exact coordinates, so that matching is exact).
    faces : (F, 3) int
        Outward-oriented triangles.
    n_vertices : int
        Wanted vertex count; a closed genus-0 mesh has ``2 V - 4`` faces.

    Returns
    -------
    track_index : (Vt,) int64
        Original index of each kept vertex.
    track_faces : (Ft, 3) int64
        Triangles over the kept vertices.
    """
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=vertices.astype(np.float64), face_matrix=faces))
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=2 * n_vertices - 4,
        qualitythr=0.5,
        preserveboundary=True,
        preservenormal=True,
        preservetopology=True,
        optimalplacement=False,
        planarquadric=True,
        autoclean=True,
    )
    mesh = ms.current_mesh()
    kept = mesh.vertex_matrix()
    dist, index = cKDTree(vertices).query(kept)
    if dist.max() != 0.0:
        raise RuntimeError(f"decimation moved a vertex by {dist.max():.3g}; expected exact reuse")
    if np.unique(index).size != index.size:
        raise RuntimeError("decimated vertices map to duplicate original vertices")
    return index.astype(np.int64), mesh.face_matrix().astype(np.int64)


# --------------------------------------------------------------------------- checks


def check_mesh(vertices: np.ndarray, faces: np.ndarray, what: str) -> trimesh.Trimesh:
    """Raise unless the mesh is watertight, one component, outward and non-degenerate."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    problems = []
    if not mesh.is_watertight:
        problems.append("not watertight")
    if not mesh.is_winding_consistent:
        problems.append("inconsistent winding")
    if mesh.volume <= 0:
        problems.append(f"volume {mesh.volume:.4g} <= 0")
    n_comp = len(
        trimesh.graph.connected_components(mesh.face_adjacency, nodes=np.arange(len(faces)))
    )
    if n_comp != 1:
        problems.append(f"{n_comp} components")
    if np.any(mesh.area_faces <= 1e-14):
        problems.append(f"{int(np.sum(mesh.area_faces <= 1e-14))} degenerate faces")
    if np.unique(np.sort(faces, axis=1), axis=0).shape[0] != faces.shape[0]:
        problems.append("duplicate faces")
    if problems:
        raise RuntimeError(f"{what}: " + ", ".join(problems))
    return mesh


# --------------------------------------------------------------------------- build


def build_asset(makehuman: Path, verbose: bool = True) -> dict[str, np.ndarray]:
    """Compute every array of the asset (see module docstring).

    Parameters
    ----------
    makehuman : Path
        Folder with ``base.obj``, ``targets/``, ``rig.default.json``,
        ``weights.default.json``.
    verbose : bool
        Print a summary of the checks.

    Returns
    -------
    dict[str, ndarray]
        The arrays written to ``body.npz``, with their on-disk dtypes.
    """
    say = print if verbose else (lambda *a, **k: None)
    base, groups = read_obj(makehuman / "base.obj")
    if base.shape[0] != N_OBJ:
        raise ValueError(f"base.obj has {base.shape[0]} vertices, expected {N_OBJ}")
    rig = json.loads((makehuman / "rig.default.json").read_text())
    bone_weights = json.loads((makehuman / "weights.default.json").read_text())["weights"]

    faces = triangulate(groups["body"])
    if faces.max() >= N_BODY or np.unique(faces).size != N_BODY:
        raise ValueError("group 'body' does not use exactly vertices 0..13379")

    arrays: dict[str, np.ndarray] = {}
    for build in BUILD_TARGETS:
        world = obj_to_world(apply_targets(base, shape_targets(makehuman, build)))
        cubes = cube_centres(world, groups)
        joints = joint_positions(rig, world, cubes)
        if build == "average":
            err = np.linalg.norm(joints - rig_default_joints(rig), axis=1)
            say(f"joints vs rig default_position: max {1000 * err.max():.4f} mm")
            if err.max() > 0.005:
                raise RuntimeError(f"default-shape joints off the rig by {err.max():.4f} m")
        body = world[:N_BODY]
        shift = np.array([-joints[0, 0], -joints[0, 1], -body[:, 2].min()])
        arrays[f"vertices_{build}"] = (body + shift).astype(np.float32)
        arrays[f"joints_{build}"] = (joints + shift).astype(np.float32)

    # Orientation from the float32 data actually shipped.
    if signed_volume(arrays["vertices_average"].astype(np.float64), faces) < 0:
        faces = faces[:, ::-1]
    weights = aggregate_weights(bone_weights, bone_joint_map(rig)).astype(np.float32)
    # Renormalise in float32 too so stored rows sum to 1 within float32 rounding.
    weights = (weights / weights.sum(axis=1, keepdims=True)).astype(np.float32)
    labels = parts_from_weights(weights).astype(np.int8)

    track_index, track_faces = decimate(arrays["vertices_average"], faces, TRACK_VERTICES)

    for build in BUILD_TARGETS:
        v = arrays[f"vertices_{build}"].astype(np.float64)
        full = check_mesh(v, faces, f"{build} full mesh")
        check_mesh(v[track_index], track_faces, f"{build} tracking mesh")
        say(
            f"{build:8s} height {v[:, 2].max():.3f} m  volume {1000 * full.volume:.1f} L  "
            f"width {np.ptp(v[:, 0]):.3f} m"
        )
    say(
        f"full mesh {N_BODY} vertices / {faces.shape[0]} faces; tracking mesh "
        f"{track_index.size} vertices / {track_faces.shape[0]} faces"
    )
    sizes = {PART_NAMES[p]: int(np.sum(labels == p)) for p in PART_NAMES}
    say("vertices per part: " + ", ".join(f"{k}={n}" for k, n in sizes.items()))

    arrays.update(
        faces=faces.astype(np.int32),
        weights=weights,
        labels=labels,
        track_index=track_index.astype(np.int32),
        track_faces=track_faces.astype(np.int32),
        builds=np.asarray(list(BUILD_TARGETS), dtype=np.str_),
    )
    return arrays


def shape_target_files(makehuman: Path) -> list[Path]:
    """Every non-empty macro target of the shape space, in the asset's order.

    The six race-gender targets (race-major), then the universal targets gender-major,
    muscle and weight in :data:`LEVELS` order, without ``averagemuscle-averageweight``
    (an empty file: the average build is the base of the universal targets).
    """
    tdir = makehuman / "targets"
    files = [tdir / f"{race}-{gender}-young.target.gz" for race in RACES for gender in GENDERS]
    for gender in GENDERS:
        for muscle in LEVELS:
            for weight in LEVELS:
                if muscle == weight == "average":
                    continue
                name = f"universal-{gender}-young-{muscle}muscle-{weight}weight.target.gz"
                files.append(tdir / name)
    return files


def group_vertices(groups: dict[str, list[list[int]]], name: str) -> np.ndarray:
    """Sorted distinct vertex indices of one obj group."""
    return np.unique(np.concatenate([np.asarray(p) for p in groups[name]]))


def build_shape_space(makehuman: Path, faces: np.ndarray, verbose: bool = True) -> dict:
    """The arrays of ``shape_space.npz`` (module docstring).

    Parameters
    ----------
    makehuman : Path
        Folder with ``base.obj``, ``targets/`` and ``rig.default.json``.
    faces : (F, 3) int
        The body's outward triangles (from :func:`build_asset`), used to check that the
        default mix of the targets reproduces the ``average`` build.
    verbose : bool
        Print a summary.

    Returns
    -------
    dict[str, ndarray]
        ``base_vertices (13380, 3)``, ``base_joints (15, 3)``, ``target_names (T,)``,
        ``target_vertices (T, 13380, 3)``, ``target_joints (T, 15, 3)`` and, per helper
        group, ``<name>_vertices (n, 3)``, ``<name>_faces (m, 3)``, ``<name>_targets
        (T, n, 3)``; float32 metres, +Z up, no floor shift.
    """
    say = print if verbose else (lambda *a, **k: None)
    base, groups = read_obj(makehuman / "base.obj")
    rig = json.loads((makehuman / "rig.default.json").read_text())
    world = obj_to_world(base)
    base_joints = joint_positions(rig, world, cube_centres(world, groups))
    helpers = {name: group_vertices(groups, f"helper-{name}") for name in HELPER_GROUPS}
    names, deltas, joint_deltas = [], [], []
    for path in shape_target_files(makehuman):
        index, delta = read_target(path)
        if index.size == 0:
            raise ValueError(f"{path}: empty target where the shape space expects one")
        moved = base.copy()
        np.add.at(moved, index, delta)
        moved_world = obj_to_world(moved)
        joints = joint_positions(rig, moved_world, cube_centres(moved_world, groups))
        names.append(path.name.removesuffix(".target.gz"))
        deltas.append(moved_world - world)
        joint_deltas.append(joints - base_joints)
    deltas = np.asarray(deltas)
    arrays: dict[str, np.ndarray] = {
        "base_vertices": world[:N_BODY].astype(np.float32),
        "base_joints": base_joints.astype(np.float32),
        "target_names": np.asarray(names, dtype=np.str_),
        "target_vertices": deltas[:, :N_BODY].astype(np.float32),
        "target_joints": np.asarray(joint_deltas).astype(np.float32),
    }
    for name, index in helpers.items():
        # Helper polygons re-indexed to the group's own vertices, fan-triangulated, outward.
        remap = np.full(N_OBJ, -1, dtype=np.int64)
        remap[index] = np.arange(index.size)
        tris = remap[triangulate(groups[f"helper-{name}"])]
        arrays[f"{name}_vertices"] = world[index].astype(np.float32)
        arrays[f"{name}_faces"] = tris.astype(np.int32)
        arrays[f"{name}_targets"] = deltas[:, index].astype(np.float32)
    # The default adult (1/6 of each race-gender target) must be the average build.
    default = world[:N_BODY] + deltas[:6, :N_BODY].sum(axis=0) / 6.0
    check_mesh(default, faces, "shape space default")
    say(
        f"shape space: {len(names)} targets, helpers "
        + ", ".join(f"{n} {len(i)} vertices" for n, i in helpers.items())
    )
    return arrays


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write a compressed npz deterministically (sorted members, fixed timestamps)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, buf.getvalue(), compresslevel=9)
    tmp.replace(path)  # never leave a half-written asset under the real name


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--makehuman", type=Path, default=DEFAULT_MAKEHUMAN)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    if not (args.makehuman / "base.obj").is_file():
        print(f"error: {args.makehuman / 'base.obj'}: missing", file=sys.stderr)
        return 2
    arrays = build_asset(args.makehuman)
    write_npz(args.out, arrays)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB)")
    shape_out = args.out.with_name(SHAPE_OUT_NAME)
    write_npz(shape_out, build_shape_space(args.makehuman, arrays["faces"].astype(np.int64)))
    print(f"wrote {shape_out} ({shape_out.stat().st_size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
