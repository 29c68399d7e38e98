"""Tests of the visual hull stage (perfcap.hull).

Synthetic scenes: the built-in body (rest pose at 640x480, a simple pose at 1024x768)
rendered into an 8-view ring. Ground truth is the body surface: its vertices plus
uniform surface samples. "Outside by d" is measured against the hull *mesh*: the signed
distance along the normal of the nearest of many samples of the hull surface (the
mesh is closed and oriented, so this is positive outside and near the true distance).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from perfcap.body import load_body, pose_body
from perfcap.cameras import Camera
from perfcap.errors import InputError
from perfcap.hull import (
    HullResult,
    carve_hull,
    occupancy,
    prepare_view,
    prepare_views,
    read_hull,
    view_values,
    winding,
    write_hull,
)
from perfcap.io import read_mesh_comments
from perfcap.render import add_holes, add_occluder, render_silhouette
from perfcap.skeleton import JOINT_NAMES
from perfcap.synth import make_rig

VOXEL = 0.01


class Scene:
    """A body mesh, its ground-truth surface samples, cameras and silhouettes."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, width: int, height: int):
        self.vertices, self.faces = vertices, faces
        mesh = trimesh.Trimesh(vertices, faces, process=False)
        self.samples = np.concatenate(
            [vertices, trimesh.sample.sample_surface(mesh, 20000, seed=0)[0]]
        )
        self.cameras = make_rig("ring", 8, 3.5, [1.0, 2.2], width, height, vertices)
        self.masks = [render_silhouette(c, vertices, faces) for c in self.cameras]


def simple_pose(body) -> np.ndarray:
    """Left arm raised sideways, right elbow and left knee bent (local rotations)."""
    local = np.tile(np.eye(3), (15, 1, 1))
    turns = {"shoulder_l": ("y", -50), "elbow_r": ("x", -60), "knee_l": ("x", 40)}
    for joint, (axis, degrees) in turns.items():
        local[JOINT_NAMES.index(joint)] = Rotation.from_euler(axis, degrees, True).as_matrix()
    vertices, _ = pose_body(body, local, np.zeros(3))
    return vertices


@pytest.fixture(scope="module")
def rest() -> Scene:
    body = load_body("average", "full")
    return Scene(body.vertices, body.faces, 640, 480)


@pytest.fixture(scope="module")
def posed() -> Scene:
    body = load_body("average", "full")
    return Scene(simple_pose(body), body.faces, 1024, 768)


@pytest.fixture(scope="module")
def rest_hull(rest: Scene) -> HullResult:
    return carve_hull(rest.cameras, rest.masks, frame=0)


@pytest.fixture(scope="module")
def posed_hull(posed: Scene) -> HullResult:
    return carve_hull(posed.cameras, posed.masks, frame=0)


def outside_distance(points: np.ndarray, hull: HullResult, samples: int = 300_000) -> np.ndarray:
    """Signed distance of points outside a closed oriented hull mesh (negative inside)."""
    mesh = trimesh.Trimesh(hull.vertices, hull.faces, process=False)
    surface, face = trimesh.sample.sample_surface(mesh, samples, seed=1)
    _, nearest = cKDTree(surface).query(points)
    return np.einsum("ij,ij->i", points - surface[nearest], mesh.face_normals[face[nearest]])


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.count_nonzero(a & b) / np.count_nonzero(a | b))


def hull_occupancy(scene: Scene, hull: HullResult, points: np.ndarray, **options) -> np.ndarray:
    """The hull's own occupancy function (metres, positive inside) at points."""
    views = prepare_views(scene.cameras, scene.masks, hull.voxel_size, hull.box)
    return occupancy(views, points, box=hull.box, **options)


# ---------------------------------------------------------------------------------------
# Clean sequences
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["rest", "posed"])
def test_ground_truth_surface_is_inside_the_hull(name: str, request) -> None:
    scene = request.getfixturevalue(name)
    hull = request.getfixturevalue(f"{name}_hull")
    # The carved volume (occupancy) holds every sample within a voxel: only the binary
    # masks' half-pixel quantisation puts rim points slightly outside.
    assert hull_occupancy(scene, hull, scene.samples).min() > -VOXEL
    # The mesh too, except where marching cubes cannot follow parts thinner than a
    # voxel (fingertips): a handful of samples, never by more than two voxels.
    outside = outside_distance(scene.samples, hull)
    assert np.mean(outside <= VOXEL) >= 0.998
    assert outside.max() <= 2 * VOXEL


@pytest.mark.parametrize("name", ["rest", "posed"])
def test_reprojection_matches_every_silhouette(name: str, request) -> None:
    scene = request.getfixturevalue(name)
    hull = request.getfixturevalue(f"{name}_hull")
    for camera, mask in zip(scene.cameras, scene.masks, strict=True):
        rendered = render_silhouette(camera, hull.vertices, hull.faces)
        assert iou(rendered, mask) >= 0.97, camera.name


def test_normals_are_unit_and_outward(rest: Scene, rest_hull: HullResult) -> None:
    lengths = np.linalg.norm(rest_hull.normals, axis=1)
    np.testing.assert_allclose(lengths, 1.0, atol=1e-6)
    moved = rest_hull.vertices + VOXEL * rest_hull.normals
    assert np.mean(hull_occupancy(rest, rest_hull, moved) < 0) >= 0.99


def test_mesh_is_closed_without_duplicates(rest_hull: HullResult) -> None:
    hull = rest_hull
    assert not hull.empty and len(hull.vertices) > 10000
    assert len(np.unique(hull.vertices, axis=0)) == len(hull.vertices)
    mesh = trimesh.Trimesh(hull.vertices, hull.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0  # outward winding
    assert np.all(mesh.area_faces > 0)
    assert hull.views_used == tuple(f"cam{i:02d}" for i in range(8))
    assert hull.views_missing == ()
    assert hull.stats["vertices"] == len(hull.vertices)
    assert hull.stats["clipped_vertices"] == 0
    # The automatic box holds the body and is not much larger.
    assert np.all(hull.box[0] <= hull.vertices.min(axis=0))
    assert np.all(hull.box[1] >= hull.vertices.max(axis=0))
    assert np.all(hull.box[1] - hull.box[0] < 2.0)


def test_voxel_size_sets_the_density(rest: Scene, rest_hull: HullResult) -> None:
    coarse = carve_hull(rest.cameras, rest.masks, voxel_size=0.02)
    ratio = len(rest_hull.vertices) / len(coarse.vertices)
    assert 3.0 < ratio < 5.0  # vertices grow with the inverse square of the voxel


# ---------------------------------------------------------------------------------------
# Robustness options
# ---------------------------------------------------------------------------------------


def damaged(masks: list[np.ndarray], kind: str) -> list[np.ndarray]:
    """Masks with an occluder or holes in view 2 (a side view)."""
    out = list(masks)
    rng = np.random.default_rng(7)
    if kind == "occluder":
        out[2] = add_occluder(masks[2], 0.3, rng)
    else:
        out[2] = add_holes(masks[2], 12, 10.0, rng)
    assert np.count_nonzero(masks[2] & ~out[2]) > 500  # the damage removes body pixels
    return out


@pytest.mark.parametrize("kind", ["occluder", "holes"])
def test_tolerance_keeps_the_body_whole(rest: Scene, kind: str) -> None:
    masks = damaged(rest.masks, kind)
    strict = carve_hull(rest.cameras, masks)
    assert np.mean(outside_distance(rest.samples, strict) > VOXEL) > 0.002  # body cut
    tolerant = carve_hull(rest.cameras, masks, tolerance=1)
    outside = outside_distance(rest.samples, tolerant)
    assert np.mean(outside <= VOXEL) >= 0.998
    assert outside.max() <= 2 * VOXEL


def test_missing_view_carves_with_the_others(rest: Scene) -> None:
    masks: list[np.ndarray | None] = list(rest.masks)
    masks[3] = None
    hull = carve_hull(rest.cameras, masks)
    assert hull.views_missing == ("cam03",)
    assert "cam03" not in hull.views_used and len(hull.views_used) == 7
    assert np.mean(outside_distance(rest.samples, hull) <= VOXEL) >= 0.998
    for camera, mask in zip(rest.cameras, masks, strict=True):
        if mask is not None:
            rendered = render_silhouette(camera, hull.vertices, hull.faces)
            assert iou(rendered, mask) >= 0.97, camera.name


def zoomed_first_camera(rest: Scene, zoom: float) -> tuple[list[Camera], list[np.ndarray]]:
    """The rig with camera 0 zoomed in so that the legs leave its image."""
    cam = rest.cameras[0]
    K = cam.K.copy()
    K[0, 0] *= zoom
    K[1, 1] *= zoom
    cameras = [Camera(cam.name, cam.width, cam.height, K, cam.R, cam.t), *rest.cameras[1:]]
    return cameras, [render_silhouette(c, rest.vertices, rest.faces) for c in cameras]


def test_outside_policy(rest: Scene) -> None:
    cameras, masks = zoomed_first_camera(rest, 2.0)
    assert masks[0][-1].any()  # the subject leaves the image at the bottom
    kept = carve_hull(cameras, masks)  # default: a view does not vote outside its image
    assert kept.vertices[:, 2].min() < 0.02  # feet kept
    assert np.mean(outside_distance(rest.samples, kept) <= VOXEL) >= 0.998
    carved = carve_hull(cameras, masks, outside_policy="carve")
    assert carved.vertices[:, 2].min() > 0.2  # what camera 0 cannot see is carved
    pixels, _ = cameras[0].project(carved.vertices)
    voxel_px = VOXEL * cameras[0].K[1, 1] / 3.0  # a voxel at the nearest body depth
    assert pixels[:, 1].max() <= cameras[0].height - 0.5 + voxel_px


def test_explicit_box_caps_the_hull(rest: Scene) -> None:
    box = np.array([[-1.0, -1.0, 0.6], [1.0, 1.0, 1.2]])
    hull = carve_hull(rest.cameras, rest.masks, box=box)
    assert not hull.stats["box_auto"]
    np.testing.assert_array_equal(hull.box, box)
    assert np.all(hull.vertices >= box[0] - 1e-6) and np.all(hull.vertices <= box[1] + 1e-6)
    assert hull.stats["clipped_vertices"] > 0
    mesh = trimesh.Trimesh(hull.vertices, hull.faces, process=False)
    assert mesh.is_watertight and mesh.volume > 0


def test_automatic_box_is_the_cones_extent_by_linear_programmes(rest: Scene) -> None:
    """The box from the cones' vertices equals six linear programmes per cone subset."""
    from scipy.optimize import linprog

    from perfcap.hull import _polytope_box, _silhouette_halfspaces

    views = zip(rest.cameras, rest.masks, strict=True)
    cones = [_silhouette_halfspaces(c, m, True) for c, m in views]
    bounds = np.array([[-5.0, -5.0, -5.0], [5.0, 5.0, 5.0]])
    rng = np.random.default_rng(3)
    for size in (2, 3, len(cones)):
        subset = rng.choice(len(cones), size, replace=False)
        A = np.vstack([cones[i][0] for i in subset])
        b = np.concatenate([cones[i][1] for i in subset])
        expected = np.empty((2, 3))
        for axis in range(3):
            for side, sign in ((0, 1.0), (1, -1.0)):
                c = np.zeros(3)
                c[axis] = sign
                res = linprog(c, A_ub=A, b_ub=b, bounds=bounds.T.tolist(), method="highs")
                expected[side, axis] = res.x[axis]
        np.testing.assert_allclose(_polytope_box(A, b, bounds), expected, atol=1e-7)
    # A cone cut by a half-space behind its camera: nothing is left.
    away = (np.vstack([cones[0][0], -cones[0][0][-1:]]), np.append(cones[0][1], -100.0))
    assert _polytope_box(*away, bounds) is None


def test_lens_distortion(rest: Scene) -> None:
    dist = np.array([-0.25, 0.08, 0.001, -0.001, 0.0])
    cameras = [Camera(c.name, c.width, c.height, c.K, c.R, c.t, dist) for c in rest.cameras]
    masks = [render_silhouette(c, rest.vertices, rest.faces) for c in cameras]
    hull = carve_hull(cameras, masks)
    assert np.mean(outside_distance(rest.samples, hull) <= VOXEL) >= 0.998
    for camera, mask in zip(cameras, masks, strict=True):
        assert iou(render_silhouette(camera, hull.vertices, hull.faces), mask) >= 0.97


def test_folded_lens_points_do_not_vote_inside() -> None:
    # With k1 < 0 the radial model r (1 + k1 r^2) returns to 0 at r = 1 / sqrt(-k1): a
    # point 61 degrees off-axis lands on the image centre. It must count as unseen, not
    # as inside this all-foreground silhouette.
    dist = np.array([-0.3, 0.0, 0.0, 0.0, 0.0])
    K = [[50, 0, 31.5], [0, 50, 23.5], [0, 0, 1]]
    camera = Camera("c", 64, 48, K, np.eye(3), np.zeros(3), dist)
    folded = np.array([[np.sqrt(1 / 0.3), 0.0, 1.0]])
    pixels, _ = camera.project(folded)
    np.testing.assert_allclose(pixels[0], [31.5, 23.5], atol=1e-9)
    view = prepare_view(camera, np.ones((48, 64), dtype=bool), margin_px=4)
    a, b = view_values(view, folded)
    assert b[0] < 0  # not seen inside the silhouette
    assert a[0] > 0  # and, under 'no_vote', not carved either
    a, _ = view_values(prepare_view(camera, np.ones((48, 64), bool), 4, "carve"), folded)
    assert a[0] < 0


# ---------------------------------------------------------------------------------------
# Degenerate input
# ---------------------------------------------------------------------------------------


def test_empty_masks_give_an_empty_hull(rest: Scene, tmp_path) -> None:
    hull = carve_hull(rest.cameras, [np.zeros_like(m) for m in rest.masks], frame=4)
    assert hull.empty and hull.vertices.shape == (0, 3) and hull.faces.shape == (0, 3)
    path = tmp_path / "empty.ply"
    write_hull(path, hull)
    back = read_hull(path)
    assert back.empty and back.vertices.shape == (0, 3) and back.normals.shape == (0, 3)
    assert back.views_used == hull.views_used


def test_inconsistent_silhouettes_give_an_empty_hull(rest: Scene) -> None:
    masks = list(rest.masks)
    masks[0] = np.roll(masks[0], masks[0].shape[1] // 2, axis=1)  # subject moved away
    hull = carve_hull(rest.cameras, masks)
    assert hull.empty and len(hull.vertices) == 0


def test_single_view_is_an_error_naming_the_frame(rest: Scene) -> None:
    masks = [rest.masks[0]] + [None] * 7
    with pytest.raises(InputError, match="frame 7: 1 usable view"):
        carve_hull(rest.cameras, masks, frame=7)
    with pytest.raises(InputError, match="at least 3"):
        carve_hull(rest.cameras[:2], rest.masks[:2], min_views=3)


def test_bad_arguments(rest: Scene) -> None:
    with pytest.raises(InputError, match="8 cameras but 7"):
        carve_hull(rest.cameras, rest.masks[:7])
    with pytest.raises(InputError, match="camera cam01: silhouette is 32x16"):
        carve_hull(rest.cameras, [rest.masks[0], np.zeros((16, 32), bool), *rest.masks[2:]])
    with pytest.raises(InputError, match="outside_policy"):
        carve_hull(rest.cameras, rest.masks, outside_policy="ignore")
    with pytest.raises(InputError, match="voxel_size"):
        carve_hull(rest.cameras, rest.masks, voxel_size=0.0)
    with pytest.raises(InputError, match="tolerance"):
        carve_hull(rest.cameras, rest.masks, tolerance=-1)
    with pytest.raises(InputError, match="box"):
        carve_hull(rest.cameras, rest.masks, box=np.array([[0, 0, 0], [1, -1, 1.0]]))


# ---------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------


def test_write_read_round_trip(rest: Scene, tmp_path) -> None:
    masks: list[np.ndarray | None] = list(rest.masks)
    masks[5] = None
    hull = carve_hull(rest.cameras, masks, voxel_size=0.02, frame=3)
    path = tmp_path / "000003.ply"
    write_hull(path, hull)
    back = read_hull(path)
    np.testing.assert_allclose(back.vertices, hull.vertices, atol=1e-6)
    np.testing.assert_array_equal(back.faces, hull.faces)
    np.testing.assert_allclose(back.normals, hull.normals, atol=1e-6)
    assert back.views_used == hull.views_used and back.views_missing == ("cam05",)
    assert back.empty is False and back.voxel_size == 0.02
    np.testing.assert_array_equal(back.box, hull.box)
    # Everything but the wall-clock times, which the file leaves out (reproducible bytes).
    timeless = {k: v for k, v in hull.stats.items() if not k.startswith("seconds")}
    assert back.stats == json.loads(json.dumps(timeless)) and "seconds_total" in hull.stats
    assert any(line.startswith("perfcap_hull ") for line in read_mesh_comments(path))
    # Any other reader sees a plain mesh with normals.
    mesh = trimesh.load(path, process=False)
    assert len(mesh.vertices) == len(hull.vertices) and len(mesh.faces) == len(hull.faces)


# ---------------------------------------------------------------------------------------
# Real data
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("frame", [0, 19])
def test_crane_hull_reprojects_into_the_silhouettes(crane_dir, frame: int) -> None:
    from perfcap.dataset import VlasicDataset

    dataset = VlasicDataset(crane_dir)
    masks = [dataset.silhouette(c.name, frame) for c in dataset.cameras]
    hull = carve_hull(dataset.cameras, masks, frame=frame)
    inside, covered = [], []
    for camera, mask in zip(dataset.cameras, masks, strict=True):
        rendered = render_silhouette(camera, hull.vertices, hull.faces)
        common = np.count_nonzero(rendered & mask)
        inside.append(common / np.count_nonzero(rendered))
        covered.append(common / np.count_nonzero(mask))
    # Camera4's silhouette holds a ~1800-pixel false blob at the image border (4% of
    # it) that no hull can explain: its coverage sits just above the bound. The README
    # reports >= 99.3 % of the hull inside every silhouette (bound: 2x its 0.7 %).
    assert min(inside) >= 0.985 and np.mean(inside) >= 0.99, inside
    assert min(covered) >= 0.95 and np.mean(covered) >= 0.98, covered


def test_winding_tells_outward_inward_and_open_meshes_apart() -> None:
    """+1 for an outward icosphere, -1 with its faces flipped or its vertices mirrored
    (the same topology, so the cached closedness must not decide the sign), 0 with one
    face removed or a face's vertex order broken (an edge then runs the same way in
    two faces)."""
    ico = trimesh.creation.icosphere(subdivisions=2)
    v, f = np.asarray(ico.vertices), np.asarray(ico.faces)
    assert winding(v, f) == 1
    assert winding(v * np.array([-1.0, 1.0, 1.0]), f) == -1
    assert winding(v, f[:, ::-1]) == -1
    assert winding(v, f[1:]) == 0
    broken = f.copy()
    broken[0] = broken[0, ::-1]
    assert winding(v, broken) == 0
    assert winding(v, f[:0]) == 0
    assert winding(v, f) == 1
