"""Tests of the built-in body's shape space (perfcap.shape)."""

from __future__ import annotations

import importlib.util
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from perfcap.body import load_body, pose_body
from perfcap.errors import InputError
from perfcap.shape import (
    SEGMENTS,
    Shape,
    helper_mesh,
    shaped_body,
    standing_height,
    target_coefficients,
    target_names,
)
from perfcap.skeleton import JOINT_NAMES, N_JOINTS

REPO_ROOT = Path(__file__).resolve().parents[1]
MAKEHUMAN = REPO_ROOT.parent / "shared" / "data" / "makehuman"
SPACE = Path(str(resources.files("perfcap").joinpath("assets", "shape_space.npz")))
J = {n: i for i, n in enumerate(JOINT_NAMES)}


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def bone(joints: np.ndarray, a: str, b: str) -> float:
    return float(np.linalg.norm(joints[J[a]] - joints[J[b]]))


@pytest.mark.parametrize(("build", "weight"), [("average", 0.5), ("heavy", 1.0), ("slim", 0.0)])
@pytest.mark.parametrize("resolution", ["full", "track"])
def test_the_three_builds_are_points_of_the_shape_space(build, weight, resolution):
    # body.npz's builds were made by adding targets directly (build script); the shape
    # space blends the same targets with MakeHuman's slider weights.
    built = load_body(build, resolution)
    shaped = shaped_body(Shape(weight=weight), resolution)
    np.testing.assert_allclose(shaped.vertices, built.vertices, atol=1e-6)
    np.testing.assert_allclose(shaped.joints, built.joints, atol=1e-6)
    np.testing.assert_array_equal(shaped.faces, built.faces)


def test_macro_coefficients_follow_makehumans_three_way_sliders():
    names = target_names()
    c = dict(
        zip(names, target_coefficients(Shape(gender=1.0, muscle=1.0, weight=0.75)), strict=True)
    )
    # Male only; muscle at max; weight 0.75 -> max 0.5, average 0.5.
    assert c["caucasian-male-young"] == pytest.approx(1 / 3)
    assert c["caucasian-female-young"] == 0.0
    assert c["universal-male-young-maxmuscle-maxweight"] == pytest.approx(0.5)
    assert c["universal-male-young-maxmuscle-averageweight"] == pytest.approx(0.5)
    assert sum(v for k, v in c.items() if "female" in k) == 0.0
    assert sum(v for k, v in c.items() if "minmuscle" in k) == 0.0
    mixed = target_coefficients(Shape(gender=0.25, race=(1.0, 0.0, 0.0)))
    m = dict(zip(names, mixed, strict=True))
    assert m["african-male-young"] == pytest.approx(0.25)
    assert m["african-female-young"] == pytest.approx(0.75)
    assert m["asian-male-young"] == 0.0


def test_gender_and_weight_change_the_body_as_makehuman_does():
    female, male = shaped_body(Shape(gender=0.0), "full"), shaped_body(Shape(gender=1.0), "full")
    assert standing_height(male) - standing_height(female) > 0.1  # 1.59 vs 1.73 m
    slim, heavy = shaped_body(Shape(weight=0.0), "full"), shaped_body(Shape(weight=1.0), "full")
    v_slim = signed_volume(slim.vertices, slim.faces)
    v_heavy = signed_volume(heavy.vertices, heavy.faces)
    assert 1.2 < v_heavy / v_slim < 1.35  # 61.2 / 48.2 L


def test_stature_is_the_standing_height_and_keeps_the_feet_on_the_floor():
    for stature in (1.5, 1.72, 2.0):
        body = shaped_body(Shape(gender=0.3, thigh=1.1, stature=stature), "full")
        assert standing_height(body) == pytest.approx(stature, abs=1e-9)
        assert body.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(body.joints[J["pelvis"], :2], 0.0, atol=1e-9)


@pytest.mark.parametrize("segment", sorted(SEGMENTS))
def test_a_segment_scale_lengthens_its_bone_only(segment):
    base = shaped_body(Shape(), "full")
    scaled = shaped_body(Shape(**{segment: 1.2}), "full")
    parent, child = SEGMENTS[segment]
    for side in ("l", "r"):
        a = parent if parent in J else f"{parent}_{side}"
        b = child if child in J else f"{child}_{side}"
        assert bone(scaled.joints, a, b) == pytest.approx(1.2 * bone(base.joints, a, b), rel=1e-9)
    # Every other bone keeps its length.
    from perfcap.skeleton import PARENTS

    names = {
        (
            SEGMENTS[segment][0] if SEGMENTS[segment][0] in J else f"{SEGMENTS[segment][0]}_{s}",
            SEGMENTS[segment][1] if SEGMENTS[segment][1] in J else f"{SEGMENTS[segment][1]}_{s}",
        )
        for s in ("l", "r")
    }
    for j in range(1, N_JOINTS):
        pair = (JOINT_NAMES[PARENTS[j]], JOINT_NAMES[j])
        if pair not in names:
            assert bone(scaled.joints, *pair) == pytest.approx(bone(base.joints, *pair), rel=1e-9)


def test_a_longer_thigh_does_not_get_thicker():
    base = shaped_body(Shape(), "full")
    long = shaped_body(Shape(thigh=1.25), "full")
    thigh = (base.labels == J["hip_l"]) & (base.weights[:, J["hip_l"]] > 0.95)

    def radius(body):
        a, b = body.joints[J["hip_l"]], body.joints[J["knee_l"]]
        u = (b - a) / np.linalg.norm(b - a)
        d = body.vertices[thigh] - a
        return np.linalg.norm(d - np.outer(d @ u, u), axis=1)

    np.testing.assert_allclose(radius(long), radius(base), atol=2e-3)


def test_random_shapes_stay_closed_outward_and_poseable():
    rng = np.random.default_rng(3)
    for _ in range(6):
        values = {name: float(rng.uniform(0.8, 1.2)) for name in SEGMENTS}
        values.update(
            gender=float(rng.uniform()),
            muscle=float(rng.uniform()),
            weight=float(rng.uniform()),
            stature=float(rng.uniform(1.5, 2.0)),
        )
        body = shaped_body(Shape(**values), "track")
        tri = body.vertices[body.faces]
        area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        assert area.min() > 0
        assert signed_volume(body.vertices, body.faces) > 0.03  # > 30 litres
        np.testing.assert_allclose(body.weights.sum(axis=1), 1.0, atol=1e-9)
        posed, joints = pose_body(body, np.tile(np.eye(3), (N_JOINTS, 1, 1)), np.zeros(3))
        np.testing.assert_allclose(posed, body.vertices, atol=1e-12)


def test_bad_shape_parameters_are_named():
    with pytest.raises(InputError, match=r"shape: stature=2.5 must be a number in \[1.2, 2.2\]"):
        Shape(stature=2.5)
    with pytest.raises(InputError, match="shape: thigh='long' must be a number"):
        Shape(thigh="long")
    with pytest.raises(InputError, match="race=.*summing to 1"):
        Shape(race=(0.5, 0.5, 0.5))
    with pytest.raises(InputError, match="unknown parameter 'height'"):
        Shape.from_dict({"height": 1.8})
    with pytest.raises(InputError, match="unknown helper mesh 'cape'"):
        helper_mesh(Shape(), "cape")


def test_shape_round_trips_through_a_dict():
    shape = Shape(gender=0.2, stature=1.81, forearm=1.05, race=(0.2, 0.3, 0.5))
    assert Shape.from_dict(shape.to_dict()) == shape
    assert shape.replace(stature=None).stature is None


def test_the_skirt_follows_the_shape_and_is_skinned_to_both_legs():
    body = shaped_body(Shape(stature=1.9), "full")
    skirt = helper_mesh(Shape(stature=1.9), "skirt")
    np.testing.assert_allclose(skirt.weights.sum(axis=1), 1.0, atol=1e-9)
    # Waist to near the ankles, scaled with the body (1.0 and 0.12 m at 1.66 m).
    assert skirt.vertices[:, 2].max() == pytest.approx(0.997 * 1.9 / 1.659, abs=0.02)
    assert skirt.vertices[:, 2].min() < body.joints[J["knee_l"], 2]
    # Skirt points on the midline between the legs take weight from both thighs' chains.
    mid = np.abs(skirt.vertices[:, 0]) < 0.02
    low = skirt.vertices[:, 2] < body.joints[J["knee_l"], 2]
    left = skirt.weights[:, [J["hip_l"], J["knee_l"], J["ankle_l"]]].sum(axis=1)
    right = skirt.weights[:, [J["hip_r"], J["knee_r"], J["ankle_r"]]].sum(axis=1)
    both = (left > 0.2) & (right > 0.2)
    assert both[mid & low].mean() > 0.5


def _build_script():
    spec = importlib.util.spec_from_file_location(
        "build_body_asset", REPO_ROOT / "scripts" / "build_body_asset.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.skipif(
    not (MAKEHUMAN / "base.obj").is_file(),
    reason=f"MakeHuman source data not found at {MAKEHUMAN} (only needed to rebuild the asset)",
)
def test_rebuilding_the_shape_space_reproduces_the_committed_arrays():
    script = _build_script()
    faces = load_body().faces
    arrays = script.build_shape_space(MAKEHUMAN, faces, verbose=False)
    with np.load(SPACE, allow_pickle=False) as npz:
        assert set(npz.files) == set(arrays)
        for name, value in arrays.items():
            np.testing.assert_array_equal(npz[name], value, err_msg=name)
