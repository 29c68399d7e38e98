"""Tests of perfcap.partition: classifiers, groups, subsampling, phantom rejection, files."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.spatial import cKDTree

from perfcap import partition as pt
from perfcap.body import load_body
from perfcap.config import section_defaults
from perfcap.errors import InputError
from perfcap.render import render_silhouette
from perfcap.skeleton import PART_JOINTS
from perfcap.synth import make_rig, make_sequence

NEAR, PHANTOM = 0.01, 0.03
"""Metres: a hull point within NEAR of the true surface is on it; beyond PHANTOM, phantom."""


@dataclass
class Frame:
    """A synthetic frame: its hull, the ground truth and the previous (perfect) fit."""

    points: np.ndarray  # (n, 3) hull vertices
    normals: np.ndarray  # (n, 3)
    truth: np.ndarray  # (n,) part of the nearest true surface point
    surface_distance: np.ndarray  # (n,) metres to the true surface
    prev: np.ndarray  # (V, 3) tracking-resolution ground truth of frame f-1
    labels: np.ndarray  # (V,)
    motion: np.ndarray  # (V,) per-vertex motion f-2 -> f-1
    mean_edge: float
    surface: np.ndarray  # (m, 3) dense true-surface samples of frame f
    surface_normals: np.ndarray  # (m, 3)


def surface_samples(vertices, faces, labels, count, seed):
    """Dense samples of a mesh surface with their parts and face normals."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    samples, face = trimesh.sample.sample_surface(mesh, count, seed=seed)
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[face], samples)
    parts = labels[faces[face, np.argmax(bary, axis=1)]]
    return samples, parts, mesh.face_normals[face]


def make_frame(motion: str, n_frames: int, frame: int, rig: str, cameras: int) -> Frame:
    """Render one frame of a synthetic clip, carve its hull and gather the ground truth."""
    from perfcap.hull import carve_hull

    params = section_defaults("synth")
    params.update(motion=motion, frames=n_frames, rig=rig, cameras=cameras)
    seq = make_sequence(params)
    body = seq.body
    track = load_body(params["build"], "track")
    posed = {f: seq.vertices(f) for f in (frame - 2, frame - 1, frame)}
    cams = make_rig(
        rig,
        cameras,
        float(params["radius"]),
        list(params["camera_heights"]),
        int(params["width"]),
        int(params["height"]),
        np.concatenate(list(posed.values())),
    )
    masks = [render_silhouette(cam, posed[frame], body.faces) for cam in cams]
    hull = carve_hull(cams, masks, voxel_size=0.01, frame=frame)
    surface, parts, normals = surface_samples(posed[frame], body.faces, body.labels, 200_000, 0)
    dist, idx = cKDTree(surface).query(hull.vertices)
    prev, prev2 = seq.vertices(frame - 1, track), seq.vertices(frame - 2, track)
    corners = prev[track.faces]
    edge = float(np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).mean())
    return Frame(
        points=hull.vertices,
        normals=hull.normals,
        truth=parts[idx],
        surface_distance=dist,
        prev=prev,
        labels=track.labels,
        motion=pt.observed_motion(prev, prev2),
        mean_edge=edge,
        surface=surface,
        surface_normals=normals,
    )


@pytest.fixture(scope="module")
def jumping_frame() -> Frame:
    """Jumping jacks, 8 views, a frame in full swing (arms and legs moving fast)."""
    return make_frame("jumping_jacks", 39, 9, "ring", 8)


@pytest.fixture(scope="module")
def crossed_frame() -> Frame:
    """Crossed forearms seen by the 4 HumanEva corner views: much phantom volume."""
    return make_frame("arms_cross", 90, 45, "humaneva", 4)


def partition(frame: Frame, **options) -> dict[str, np.ndarray]:
    return pt.partition_frame(
        frame.points,
        frame.normals,
        frame.prev,
        frame.labels,
        mean_edge=frame.mean_edge,
        motion=frame.motion,
        frame=1,
        **options,
    )


# --- accuracy and phantom rejection on rendered frames ------------------------------


# Measured accuracies on the true surface (bounds: about 2.5x the error): knn 97.7 %
# (jumping) and 98.9 % (crossed), the SVM 96.9 %, the forest 97.3 %.
@pytest.mark.parametrize(("fixture", "bound"), [("jumping_frame", 0.945), ("crossed_frame", 0.975)])
def test_default_classifier_labels_true_surface(fixture, bound, request):
    frame = request.getfixturevalue(fixture)
    near = frame.surface_distance < NEAR
    assert near.sum() > 5000
    targets = partition(frame)
    part, _ = pt.classify(frame.points, pt.train_classifier(frame.prev, frame.labels))
    accuracy = np.mean(part[near] == frame.truth[near])
    assert accuracy >= bound, accuracy
    # Points the distance criterion kept carry the classifier's part.
    inlier = targets["group"] != pt.GROUP_OUTLIER
    np.testing.assert_array_equal(targets["part"][inlier], part[inlier])
    assert np.mean(targets["part"][inlier & near] == frame.truth[inlier & near]) >= bound


@pytest.mark.parametrize("method", ["svm_linear_platt", "random_forest"])
def test_other_classifiers_label_true_surface(jumping_frame, method):
    frame = jumping_frame
    near = frame.surface_distance < NEAR
    fitted = pt.train_classifier(frame.prev, frame.labels, method, seed=0)
    part, prob = pt.classify(frame.points[near], fitted)
    assert np.mean(part == frame.truth[near]) >= 0.925
    assert np.all((prob >= 0) & (prob <= 1))


def test_outliers_catch_phantom_points_of_crossed_arms(crossed_frame):
    frame = crossed_frame
    phantom = frame.surface_distance > PHANTOM
    near = frame.surface_distance < NEAR
    assert phantom.sum() > 1000, "the 4-view hull should have phantom volume"
    out = partition(frame)["group"] == pt.GROUP_OUTLIER
    # Measured at the default distance_factor 1: every phantom point dropped and 2.5 %
    # of the true surface (points between vertices of a still pose; 0 % at 1.5, which
    # drops 99.7 % of the phantoms); the posterior alone drops 0.1 % of the phantoms.
    assert out[phantom].mean() >= 0.99
    assert out[near].mean() < 0.06
    wide = partition(frame, distance_factor=1.5)["group"] == pt.GROUP_OUTLIER
    assert wide[phantom].mean() >= 0.99 and wide[near].mean() < 0.005
    # The posterior alone does not see the phantoms: the distance criterion does the work.
    out_posterior = partition(frame, distance_factor=0)["group"] == pt.GROUP_OUTLIER
    assert out_posterior[phantom].mean() < 0.005


def test_motion_allowance_keeps_fast_limbs(jumping_frame):
    """Without the motion term, fast-moving true surface would be dropped."""
    frame = jumping_frame
    near = frame.surface_distance < NEAR
    assert frame.motion.max() > 2 * frame.mean_edge  # the frame really moves
    with_motion = partition(frame)["group"] == pt.GROUP_OUTLIER
    without = (
        pt.partition_frame(
            frame.points,
            frame.normals,
            frame.prev,
            frame.labels,
            mean_edge=frame.mean_edge,
            motion=None,
            frame=1,
        )["group"]
        == pt.GROUP_OUTLIER
    )
    # Measured: none of the true surface dropped with the motion term, 13 % without.
    assert with_motion[near].mean() < 0.002
    assert without[near].mean() > 0.065


# --- the distance criterion on true-surface samples and a phantom blob --------------


def test_distance_criterion_drops_blob_off_the_surface(jumping_frame):
    frame = jumping_frame
    rng = np.random.default_rng(1)
    on = frame.surface[rng.choice(len(frame.surface), 3000, replace=False)]
    # A blob 8-15 cm in front of the chest, where no surface is (like a hull's phantom).
    chest = frame.prev[frame.labels == 0]
    front = chest[np.argmin(chest[:, 1])]  # the subject faces -Y
    blob = front + np.array([0.0, -0.12, 0.0]) + rng.normal(scale=0.015, size=(500, 3))
    points = np.concatenate([on, blob])
    fitted = pt.train_classifier(frame.prev, frame.labels)
    far, dist = pt.distance_outliers(points, fitted, 1.5, frame.mean_edge, frame.motion)
    assert far[3000:].mean() > 0.95
    assert far[:3000].mean() < 0.01
    assert np.all(dist >= 0)
    # A motion allowance covering the blob keeps it; the criterion switched off drops nothing.
    far_moving, _ = pt.distance_outliers(points, fitted, 1.5, frame.mean_edge, 0.5)
    assert not far_moving.any()
    assert not pt.distance_outliers(points, fitted, 0, frame.mean_edge)[0].any()
    assert not pt.distance_outliers(points, fitted, None, frame.mean_edge)[0].any()


def test_distance_outliers_get_no_part():
    rng = np.random.default_rng(0)
    prev = rng.uniform(-0.5, 0.5, size=(400, 3))
    labels = np.where(prev[:, 0] > 0, 3, 6)
    points = np.concatenate([prev[:50] + 0.001, [[5.0, 5.0, 5.0]]])
    targets = pt.partition_frame(points, np.zeros_like(points), prev, labels, mean_edge=0.05)
    assert targets["part"][-1] == pt.NO_PART
    assert targets["group"][-1] == pt.GROUP_OUTLIER
    assert not targets["keep"][-1]
    np.testing.assert_array_equal(targets["part"][:50], labels[:50])


def test_motion_of_unlabelled_vertices_is_mapped():
    prev = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    labels = np.array([-1, 3, 3])  # the first vertex is left out of training
    fitted = pt.train_classifier(prev, labels)
    points = np.array([[1.0, 0.5, 0], [2.0, 0.5, 0]])  # 0.5 m from vertices 1 and 2
    far, dist = pt.distance_outliers(points, fitted, 1.0, 0.1, np.array([9.0, 0.6, 0.0]))
    np.testing.assert_allclose(dist, 0.5)
    np.testing.assert_array_equal(far, [False, True])  # allowance 0.6 + 0.1 vs 0.0 + 0.1


def test_motion_must_match_vertices():
    prev = np.random.default_rng(0).normal(size=(20, 3))
    fitted = pt.train_classifier(prev, np.full(20, 9))
    with pytest.raises(ValueError, match="one value per previous vertex"):
        pt.distance_outliers(prev, fitted, 1.5, 0.1, np.zeros(7))


def test_estimate_mean_edge_matches_the_body():
    body = load_body("average", "track")
    corners = body.vertices[body.faces]
    true_edge = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).mean()
    assert 0.8 * true_edge < pt.estimate_mean_edge(body.vertices) < 1.05 * true_edge
    assert pt.estimate_mean_edge(np.zeros((1, 3))) == 0.0


# --- classifiers on simple data -----------------------------------------------------


@pytest.mark.parametrize("method", pt.METHODS)
def test_classifiers_separate_two_blocks(method):
    rng = np.random.default_rng(0)
    prev = rng.uniform(-1, 1, size=(600, 3))
    labels = np.where(prev[:, 2] > 0, 1, 0)  # head above, torso below
    points = np.array([[0.1, 0.2, 0.7], [-0.3, 0.1, -0.6], [0.0, 0.0, 0.02]])
    fitted = pt.train_classifier(prev, labels, method, seed=0)
    part, prob = pt.classify(points, fitted)
    np.testing.assert_array_equal(part[:2], [1, 0])
    assert np.all(prob[:2] > 0.9)
    assert prob[2] < prob[0]  # on the boundary the posterior is lower
    assert part.dtype == np.int64 and prob.dtype == np.float64


def test_knn_posterior_is_the_weighted_vote():
    prev = np.array([[0.0, 0, 0], [1.0, 0, 0], [0.0, 3, 0]])
    labels = np.array([3, 6, 6])
    fitted = pt.train_classifier(prev, labels, "knn", neighbours=2)
    part, prob = pt.classify(np.array([[0.25, 0.0, 0.0]]), fitted)
    # Weights 1/0.25 (part 3) and 1/0.75 (part 6): part 3 with 4 / (4 + 4/3) = 0.75.
    assert part[0] == 3
    assert prob[0] == pytest.approx(0.75)
    # A hull point on a vertex gets that vertex's part with certainty.
    part, prob = pt.classify(prev[1:2], fitted)
    assert part[0] == 6 and prob[0] == pytest.approx(1.0)


def test_single_part_and_unlabelled_vertices():
    rng = np.random.default_rng(0)
    prev = rng.normal(size=(50, 3))
    labels = np.full(50, 12)
    labels[:5] = pt.NO_PART  # left out of training
    for method in pt.METHODS:
        part, prob = pt.classify(prev, pt.train_classifier(prev, labels, method))
        assert np.all(part == 12) and np.all(prob == 1.0)


def test_training_errors():
    prev = np.zeros((4, 3))
    with pytest.raises(ValueError, match="unknown classifier"):
        pt.train_classifier(prev, np.zeros(4, int), "svm_rbf")
    with pytest.raises(ValueError, match="part joints"):
        pt.train_classifier(prev, np.array([0, 2, 0, 0]), "knn")  # 2 = head, a leaf
    with pytest.raises(ValueError, match="no labelled vertex"):
        pt.train_classifier(prev, np.full(4, -1), "knn")
    with pytest.raises(ValueError, match="labels"):
        pt.train_classifier(prev, np.zeros(3, int), "knn")
    with pytest.raises(ValueError, match="neighbours"):
        pt.train_classifier(prev, np.zeros(4, int), "knn", neighbours=0)


# --- groups and subsampling -----------------------------------------------------------


def test_groups_follow_the_thresholds():
    prob = np.array([1.0, 0.95, 0.9, 0.9001, 0.7, 0.5, 0.5001, 0.2, 0.0])
    np.testing.assert_array_equal(pt.assign_groups(prob), [0, 0, 1, 0, 1, 2, 1, 2, 2])
    np.testing.assert_array_equal(
        pt.assign_groups(prob, bone=0.6, joint=0.3), [0] * 5 + [1] * 2 + [2] * 2
    )
    assert pt.assign_groups(prob).dtype == np.int8
    with pytest.raises(ValueError):
        pt.assign_groups(prob, bone=0.4, joint=0.5)


@pytest.mark.parametrize("fraction", [0.0, 0.3, 0.55, 1.0])
def test_subsample_keeps_the_fraction_per_part(fraction):
    rng = np.random.default_rng(3)
    n = 5000
    part = rng.choice(PART_JOINTS, size=n, p=np.linspace(1, 10, 10) / 55)
    group = rng.choice([0, 1, 2], size=n, p=[0.7, 0.2, 0.1]).astype(np.int8)
    keep = pt.subsample(group, part, fraction, np.random.default_rng(0))
    assert keep.dtype == bool and keep.shape == (n,)
    assert np.all(keep[group == 1])
    assert not np.any(keep[group == 2])
    for p in PART_JOINTS:
        bone = (group == 0) & (part == p)
        assert keep[bone].sum() == round(fraction * bone.sum()), p
    # Random, not the first points of each part.
    if 0 < fraction < 1:
        other = pt.subsample(group, part, fraction, np.random.default_rng(1))
        assert np.any(other != keep)


def test_subsample_edge_cases():
    rng = np.random.default_rng(0)
    assert pt.subsample(np.zeros(0, np.int8), np.zeros(0, int), 0.3, rng).shape == (0,)
    keep = pt.subsample(np.array([1, 2, 1]), np.array([0, 0, 3]), 0.3, rng)
    np.testing.assert_array_equal(keep, [True, False, True])
    with pytest.raises(ValueError):
        pt.subsample(np.zeros(3), np.zeros(3), 1.5, rng)


# --- partition_frame: determinism, empty input, options -------------------------------


def test_partition_is_deterministic(jumping_frame):
    a = partition(jumping_frame, seed=4)
    b = partition(jumping_frame, seed=4)
    for key in pt.TARGET_KEYS:
        np.testing.assert_array_equal(a[key], b[key])
    c = partition(jumping_frame, seed=5)
    np.testing.assert_array_equal(a["group"], c["group"])
    assert np.any(a["keep"] != c["keep"])  # another seed draws another subsample
    # The classifier's randomness is seeded too.
    forest = [partition(jumping_frame, classifier="random_forest", seed=2) for _ in range(2)]
    np.testing.assert_array_equal(forest[0]["prob"], forest[1]["prob"])


def test_partition_output_contract(jumping_frame):
    t = partition(jumping_frame)
    n = len(jumping_frame.points)
    assert t["points"].shape == (n, 3) and t["points"].dtype == np.float32
    assert t["normals"].shape == (n, 3) and t["normals"].dtype == np.float32
    assert t["part"].dtype == np.int32 and t["prob"].dtype == np.float32
    assert t["group"].dtype == np.int8 and t["keep"].dtype == bool
    assert set(np.unique(t["part"])) <= {pt.NO_PART, *PART_JOINTS}
    bone = t["group"] == 0
    assert t["keep"][bone].mean() == pytest.approx(0.3, abs=0.01)
    assert np.all(t["keep"][t["group"] == 1]) and not np.any(t["keep"][t["group"] == 2])
    # Posterior groups (distance criterion off) follow the thresholds exactly.
    off = partition(jumping_frame, distance_factor=0, bone=0.8, joint=0.6)
    np.testing.assert_array_equal(off["group"], pt.assign_groups(off["prob"], 0.8, 0.6))


def test_empty_hull_gives_empty_targets(tmp_path):
    prev = np.random.default_rng(0).normal(size=(30, 3))
    labels = np.where(prev[:, 0] > 0, 0, 9)
    for method in pt.METHODS:
        t = pt.partition_frame(np.zeros((0, 3)), np.zeros((0, 3)), prev, labels, classifier=method)
        assert set(t) == set(pt.TARGET_KEYS)
        assert t["points"].shape == (0, 3) and t["keep"].shape == (0,)
    pt.save_targets(tmp_path / "000003.npz", t)
    back = pt.load_targets(tmp_path / "000003.npz")
    assert back["normals"].shape == (0, 3) and back["group"].dtype == np.int8


def test_partition_input_errors():
    prev = np.random.default_rng(0).normal(size=(30, 3))
    labels = np.zeros(30, int)
    with pytest.raises(ValueError, match="normals"):
        pt.partition_frame(np.zeros((4, 3)), np.zeros((3, 3)), prev, labels)
    with pytest.raises(ValueError, match="finite"):
        pt.partition_frame(np.full((1, 3), np.nan), np.zeros((1, 3)), prev, labels)
    with pytest.raises(ValueError, match="non-negative"):
        pt.partition_frame(np.zeros((1, 3)), np.zeros((1, 3)), prev, labels, frame=-1)


# --- files ----------------------------------------------------------------------------


def small_targets() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    prev = rng.normal(size=(200, 3))
    labels = np.array(PART_JOINTS)[(prev[:, 0] > 0) + 2 * (prev[:, 1] > 0)]  # four quadrants
    # Points near the fit (on bones and at the quadrant borders) and three far away.
    points = np.concatenate(
        [prev[:80] + rng.normal(scale=0.01, size=(80, 3)), np.full((3, 3), 9.0)]
    )
    normals = rng.normal(size=(83, 3))
    return pt.partition_frame(points, normals, prev, labels, frame=7, seed=1)


def test_save_load_round_trip(tmp_path):
    t = small_targets()
    assert len(np.unique(t["group"])) == 3  # every group is exercised
    path = tmp_path / "targets" / "000007.npz"
    pt.save_targets(path, t)
    back = pt.load_targets(path)
    assert list(back) == list(pt.TARGET_KEYS)
    for key in pt.TARGET_KEYS:
        np.testing.assert_array_equal(back[key], t[key])
        assert back[key].dtype == t[key].dtype


def test_corrupt_targets_files_are_named(tmp_path):
    path = tmp_path / "000001.npz"
    path.write_bytes(b"not a zip file")
    with pytest.raises(InputError, match="000001.npz"):
        pt.load_targets(path)
    with pytest.raises(InputError, match="not found"):
        pt.load_targets(tmp_path / "missing.npz")
    good = small_targets()
    cases = {
        "missing": ({k: v for k, v in good.items() if k != "prob"}, "prob"),
        "shape": ({**good, "part": good["part"][:-1]}, "part must have shape"),
        "group": ({**good, "group": np.full_like(good["group"], 3)}, "group"),
        "keep": ({**good, "keep": good["keep"].astype(np.int8)}, "keep must be boolean"),
        "prob": ({**good, "prob": good["prob"] + 2}, r"prob must lie in \[0, 1\]"),
        "nan": ({**good, "points": np.full_like(good["points"], np.nan)}, "non-finite"),
    }
    for name, (arrays, message) in cases.items():
        bad = tmp_path / f"{name}.npz"
        np.savez(bad, **arrays)
        with pytest.raises(InputError, match=message) as info:
            pt.load_targets(bad)
        assert f"{name}.npz" in str(info.value)
    with pytest.raises(InputError, match="keep"):
        pt.save_targets(tmp_path / "x.npz", {**good, "keep": np.ones_like(good["keep"])})
    assert not (tmp_path / "x.npz").exists()


def test_a_limb_that_moved_far_is_supported_and_the_rest_is_not():
    """The left arm raised 80 degrees since the previous fit: its hull points lie where
    no view's rendering of the previous fit reaches, so they are observations; the torso's,
    covered by the previous fit in every view, are not; and a point hidden inside the
    previous body (phantom volume's place) is not either."""
    from scipy.spatial.transform import Rotation

    from perfcap.body import load_body, pose_body
    from perfcap.partition import unexplained_support
    from perfcap.render import render_silhouette
    from perfcap.skeleton import JOINT_NAMES
    from perfcap.synth import make_rig

    body = load_body("average", "full")
    rest = np.tile(np.eye(3), (15, 1, 1))
    before, _ = pose_body(body, rest, np.zeros(3))
    raised = rest.copy()
    raised[JOINT_NAMES.index("shoulder_l")] = Rotation.from_euler("y", -80, True).as_matrix()
    after, _ = pose_body(body, raised, np.zeros(3))
    cameras = make_rig("ring", 8, 3.5, [1.0, 2.2], 640, 480, after)
    masks = [render_silhouette(c, after, body.faces) for c in cameras]
    moved = np.linalg.norm(after - before, axis=1)
    inside = before[np.argmin(np.linalg.norm(before - before.mean(axis=0), axis=1))]
    points = np.vstack([after, inside])
    support = unexplained_support(points, cameras, masks, before, body.faces, margin=0.02)
    assert support[:-1][moved > 0.15].mean() > 0.9
    assert support[:-1][moved < 0.005].mean() < 0.02
    assert not support[-1]
    none = unexplained_support(points, cameras, [None] * 8, before, body.faces, margin=0.02)
    assert not none.any()
    # The renderings are cropped to the silhouettes' boxes: the same answer as whole images,
    # a distorting lens included.
    from dataclasses import replace

    import cv2

    cameras[0] = replace(cameras[0], dist=np.array([-0.2, 0.05, 0.001, -0.001, 0.0]))
    masks[0] = render_silhouette(cameras[0], after, body.faces)
    expected = np.zeros(len(points), dtype=bool)
    for camera, mask in zip(cameras, masks, strict=True):
        _, depth = camera.project(before)
        grow = int(np.ceil(camera.K[0, 0] * 0.02 / np.median(depth)))
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1))
        drawn = cv2.dilate(render_silhouette(camera, before, body.faces).astype(np.uint8), disc)
        pixels, depth = camera.project(points)
        u, v = np.round(pixels).astype(int).T
        ok = (depth > 0) & (u >= 0) & (v >= 0) & (u < camera.width) & (v < camera.height)
        expected[ok] |= mask[v[ok], u[ok]] & (drawn[v[ok], u[ok]] == 0)
    got = unexplained_support(points, cameras, masks, before, body.faces, margin=0.02)
    np.testing.assert_array_equal(got, expected)


def test_supported_points_are_kept_unless_most_of_the_hull_is_unexplained():
    """A few far points some view supports stay (a punch); when most are supported the
    subject jumped, and the distance criterion keeps rejecting them (recovery's cue)."""
    from perfcap.partition import GROUP_OUTLIER, SUPPORT_LIMIT, partition_frame

    rng = np.random.default_rng(0)
    prev = rng.normal(0.0, 0.1, (400, 3))
    labels = np.where(prev[:, 0] > 0, 0, 3)
    near = prev[:300] + rng.normal(0.0, 0.002, (300, 3))
    far = prev[:40] + [0.4, 0.0, 0.0]
    points = np.vstack([near, far])
    normals = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    some = np.zeros(len(points), dtype=bool)
    some[300:] = True  # the far 40 of 340: under the limit
    options = {"mean_edge": 0.01, "motion": 0.0, "frame": 1}
    kept = partition_frame(points, normals, prev, labels, supported=some, **options)
    assert not np.any(kept["group"][300:] == GROUP_OUTLIER)
    plain = partition_frame(points, normals, prev, labels, **options)
    assert np.all(plain["group"][300:] == GROUP_OUTLIER)
    most = np.ones(len(points), dtype=bool)
    assert most.mean() > SUPPORT_LIMIT
    jumped = partition_frame(points, normals, prev, labels, supported=most, **options)
    assert np.all(jumped["group"][300:] == GROUP_OUTLIER)
