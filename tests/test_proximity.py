"""Closest points, winding numbers and signed distances on a mesh, against brute force over
every triangle and against trimesh."""

from __future__ import annotations

import numpy as np
import trimesh

from perfcap import proximity
from perfcap.body import load_body
from perfcap.proximity import (
    closest_on_triangles,
    closest_points,
    signed_distances,
    winding_numbers,
)


def brute_force(points, vertices, faces):
    """The exact answer: every point against every triangle."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    out = np.empty(len(points))
    for i, p in enumerate(points):
        q = closest_on_triangles(np.broadcast_to(p, a.shape), a, b, c)
        out[i] = np.linalg.norm(q - p, axis=1).min()
    return out


def test_closest_point_regions_of_one_triangle():
    a, b, c = np.array([0.0, 0, 0]), np.array([1.0, 0, 0]), np.array([0.0, 1, 0])
    points = np.array(
        [
            [0.2, 0.2, 0.5],  # above the face
            [-1.0, -1.0, 0.0],  # corner a
            [2.0, -0.5, 0.0],  # corner b
            [-0.2, 3.0, 1.0],  # corner c
            [0.5, -1.0, 0.0],  # edge ab
            [-1.0, 0.5, 0.0],  # edge ac
            [1.0, 1.0, 0.0],  # edge bc
        ]
    )
    expected = np.array(
        [[0.2, 0.2, 0], [0, 0, 0], [1, 0, 0], [0, 1, 0], [0.5, 0, 0], [0, 0.5, 0], [0.5, 0.5, 0]]
    )
    n = len(points)
    got = closest_on_triangles(points, np.tile(a, (n, 1)), np.tile(b, (n, 1)), np.tile(c, (n, 1)))
    np.testing.assert_allclose(got, expected, atol=1e-12)
    # A degenerate (zero-area) triangle still gives a point on it.
    line = closest_on_triangles(points[:1], a[None], b[None], (a + b)[None] / 2)
    np.testing.assert_allclose(line, [[0.2, 0.0, 0.0]], atol=1e-12)


def test_closest_points_on_the_body_are_exact():
    body = load_body("average", "full")
    rng = np.random.default_rng(0)
    near = body.vertices[rng.choice(len(body.vertices), 300, replace=False)]
    near = near + rng.normal(scale=0.01, size=near.shape)
    far = rng.uniform(-1.0, 1.0, (40, 3)) + body.vertices.mean(axis=0)
    points = np.vstack([near, far])
    closest, distance, triangle = closest_points(points, body.vertices, body.faces)
    np.testing.assert_allclose(distance, brute_force(points, body.vertices, body.faces), atol=1e-12)
    # The closest point lies on the returned triangle, at the returned distance.
    f = body.faces[triangle]
    on = closest_on_triangles(closest, *(body.vertices[f[:, i]] for i in range(3)))
    np.testing.assert_allclose(on, closest, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(points - closest, axis=1), distance, atol=1e-12)
    # trimesh agrees to its own precision (its search is not always exact).
    mesh = trimesh.Trimesh(body.vertices, body.faces, process=False)
    _, theirs, _ = trimesh.proximity.closest_point(mesh, points)
    assert np.all(distance <= theirs + 1e-12)
    np.testing.assert_allclose(distance, theirs, atol=1e-4)


def test_signed_distances_of_a_rig_agree_with_trimesh_inside_and_out(monkeypatch):
    """The body's joints (inside, the neck's a few mm out), the same 30 cm up and 5 cm to
    the side, and points around the body: trimesh's signed distance (positive inside), to
    its precision (its closest-point search is not always exact)."""
    body = load_body("average", "full")
    joints = body.joints
    rng = np.random.default_rng(1)
    around = body.vertices.mean(axis=0) + rng.uniform(-0.6, 0.6, (60, 3))
    points = np.vstack([joints, joints + [0, 0, 0.3], joints + [0.05, 0, 0], around])
    mesh = trimesh.Trimesh(body.vertices, body.faces, process=False)
    theirs = trimesh.proximity.signed_distance(mesh, points)
    ours = signed_distances(points, body.vertices, body.faces)
    assert np.sum(ours[: len(joints)] > 0) >= 14 and np.sum(ours < 0) > 20
    np.testing.assert_array_equal(np.sign(ours), np.sign(theirs))
    assert np.all(np.abs(ours) <= np.abs(theirs) + 1e-12)
    np.testing.assert_allclose(ours, theirs, atol=1e-5)
    # Through the index (a mesh past the brute-force size): the same distances.
    monkeypatch.setattr(proximity, "BRUTE_FORCE_FACES", 10)
    np.testing.assert_allclose(
        signed_distances(points, body.vertices, body.faces), ours, atol=1e-12
    )


def test_winding_numbers_are_one_inside_zero_outside_and_between_at_a_hole():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    points = np.array([[0, 0, 0], [0.5, 0.2, -0.3], [2, 0, 0], [0, -1.5, 0.5]], dtype=float)
    np.testing.assert_allclose(
        winding_numbers(points, sphere.vertices, sphere.faces), [1, 1, 0, 0], atol=1e-9
    )
    # Inward faces: -1 inside.
    inward = winding_numbers(points[:1], sphere.vertices, sphere.faces[:, ::-1])
    np.testing.assert_allclose(inward, [-1], atol=1e-9)
    # The upper half alone: a hemisphere seen from its centre covers half the sphere.
    upper = sphere.faces[sphere.vertices[sphere.faces].mean(axis=1)[:, 2] > 0]
    half = winding_numbers(points[:1], sphere.vertices, upper)
    assert 0.45 < half[0] < 0.55
