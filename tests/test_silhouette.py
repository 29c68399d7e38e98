"""The silhouette term: distance fields against scipy's exact transform, the residuals'
geometry (a sphere too large for its silhouette), their linearisation, and its effect on
a fit."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.ndimage import distance_transform_edt, map_coordinates

from perfcap import track as tr
from perfcap.cameras import Camera
from perfcap.render import render_silhouette
from perfcap.silhouette import (
    BOUNDARY_OFFSET_PX,
    distance_field,
    distance_fields,
    outside_residuals,
    projection_jacobian,
    rim_vertices,
    sample,
)


def front_camera(dist=None) -> Camera:
    """A 640x480 camera 3 m in front of the origin, looking along +y."""
    R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
    return Camera(
        "front",
        640,
        480,
        K,
        R,
        -R @ np.array([0.0, -3.0, 0.0]),
        np.zeros(5) if dist is None else dist,
    )


def side_camera() -> Camera:
    """The same camera 3 m along +x, looking back along -x."""
    R = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
    K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
    return Camera("side", 640, 480, K, R, -R @ np.array([3.0, 0.0, 0.0]))


def sphere(radius: float) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=4, radius=radius)


def test_distance_field_matches_the_exact_euclidean_transform():
    mask = np.zeros((120, 160), dtype=bool)
    mask[30:80, 40:70] = True
    mask[50:90, 90:130] = True
    field = distance_field(front_camera(), mask, margin=0.1)
    x0, y0 = field.origin
    h, w = field.distance.shape
    exact = distance_transform_edt(~mask)[y0 : y0 + h, x0 : x0 + w]
    np.testing.assert_allclose(field.distance, exact, atol=1e-3)
    # Bilinear sampling agrees with scipy's; off the crop the distance keeps growing.
    rng = np.random.default_rng(0)
    inside_crop = rng.uniform([x0, y0], [x0 + w - 1, y0 + h - 1], (500, 2))
    d, g = sample(field, inside_crop)
    ref = map_coordinates(exact, [inside_crop[:, 1] - y0, inside_crop[:, 0] - x0], order=1)
    np.testing.assert_allclose(d, ref, atol=1e-3)
    far = np.array([[x0 - 30.0, 55.0]])
    d_far, g_far = sample(field, far)
    assert d_far[0] == pytest.approx(field.distance[55 - y0, 0] + 30.0, abs=1e-3)
    np.testing.assert_allclose(g_far[0], [-1.0, 0.0])
    # Empty and missing silhouettes give no field.
    assert distance_field(front_camera(), np.zeros((10, 10), bool)) is None
    assert distance_fields([front_camera(), front_camera()], [None, mask])[0].distance.shape == (
        h,
        w,
    )


def test_rim_vertices_are_those_seen_edge_on():
    ball = sphere(0.2)
    camera = front_camera()
    index, weight = rim_vertices(camera, ball.vertices, ball.vertex_normals)
    ray = ball.vertices[index] - camera.centre
    cos = np.abs(
        np.einsum(
            "na,na->n", ray / np.linalg.norm(ray, axis=1)[:, None], ball.vertex_normals[index]
        )
    )
    assert cos.max() < 0.4 and weight.min() > 0 and weight.max() <= 1
    # The silhouette contour of a sphere seen from 3 m: |n . ray| = 0 on a small circle.
    assert len(index) > 0.2 * len(ball.vertices)


@pytest.mark.parametrize("distorted", [False, True])
def test_an_inflated_sphere_is_pulled_back_by_the_radius_difference(distorted):
    """A sphere of 0.22 m against the silhouettes of one of 0.2 m: every rim vertex
    outside is about 2 cm too far out, and one linearised step puts it on the contour."""
    dist = np.array([-0.2, 0.05, 0.0, 0.0, 0.0]) if distorted else None
    cameras = [front_camera(dist), side_camera()]
    small, big = sphere(0.2), sphere(0.22)
    masks = [render_silhouette(c, small.vertices, small.faces) for c in cameras]
    fields = distance_fields(cameras, masks)
    vertex, offset, direction, weight, rim_weight = outside_residuals(
        fields, big.vertices, big.vertex_normals, scale_px=1e6
    )
    assert len(vertex) > 100 and rim_weight >= weight.sum()
    # Edge-on vertices (the exact rim) are 2 cm outside, up to a pixel (~4 mm at 3 m).
    edge_on = weight > 0.95
    np.testing.assert_allclose(offset[edge_on], 0.02, atol=0.004)
    # The direction points away from the silhouette: inwards for the sphere.
    outward = big.vertices[vertex] / np.linalg.norm(big.vertices[vertex], axis=1)[:, None]
    assert np.all(np.einsum("na,na->n", direction, outward) > 0.8)
    # One step of -offset along the direction brings the projection to the contour.
    for field in fields:
        v, s, m, _, _ = outside_residuals([field], big.vertices, big.vertex_normals)
        pixels = field.camera.project(big.vertices[v] - s[:, None] * m)[0]
        remaining = sample(field, pixels)[0] - BOUNDARY_OFFSET_PX
        # (Inside the silhouette the field reads 0, so an overshoot shows as -0.5.)
        assert np.percentile(remaining, 95) < 0.35, field.camera.name
        assert remaining.max() < 1.0, field.camera.name
    # The true sphere sits inside its silhouettes (up to the rasterisation's half pixel).
    inside = outside_residuals(fields, small.vertices, small.vertex_normals)
    assert inside[1].size == 0 or inside[1].max() < 0.002


def test_silhouette_blocks_are_the_gauss_newton_blocks_of_their_residuals():
    """With data, rigidity and bone terms off, H and g are J^T J and J^T r of
    ``sqrt(lambda_s w / W) m . (x(v) - y)`` (finite differences of the state)."""
    track = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    from perfcap.model import build_model

    labels = np.zeros(len(track.vertices), dtype=np.int64)
    joints = np.zeros((15, 3))
    joints[:, 2] = np.linspace(-0.25, 0.25, 15)
    model = build_model(track.vertices, track.faces, joints, labels, n_patches=20)
    pm = tr.patch_model(model)
    rng = np.random.default_rng(1)
    state = tr.apply_step(tr.rest_state(pm, model.joints), 0.01 * rng.standard_normal(6 * 20 + 45))
    vertex = rng.choice(len(pm.vertices), 60, replace=False)
    direction = rng.standard_normal((60, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    offset = rng.uniform(0.001, 0.01, 60)
    weight = rng.uniform(0.2, 1.0, 60)
    rim_weight = 2.0 * weight.sum()
    opts = tr.TrackOptions(lambda_d=0.0, lambda_r=0.0, lambda_s=7.0)
    empty = tr.Assignments(*(np.zeros(0, np.int64),) * 3, np.zeros(0))
    H, g, energy = tr.normal_equations(
        pm, state, None, empty, opts, False, (vertex, offset, direction, weight, rim_weight)
    )
    x0 = tr.own_predictions(pm, state)[0][vertex]
    y = x0 - offset[:, None] * direction
    scale = np.sqrt(opts.lambda_s * weight / rim_weight)

    def residuals(s):
        x = tr.own_predictions(pm, s)[0][vertex]
        return scale * np.einsum("na,na->n", direction, x - y)

    r0 = residuals(state)
    assert np.isclose(r0 @ r0, energy["total"], rtol=1e-9)
    n = 6 * pm.n_patches
    J = np.empty((len(r0), n))
    for i in range(n):
        step = np.zeros(n + 45)
        step[i] = 1e-6
        J[:, i] = (
            residuals(tr.apply_step(state, step)) - residuals(tr.apply_step(state, -step))
        ) / 2e-6
    np.testing.assert_allclose(H.toarray()[:n, :n], J.T @ J, atol=1e-7 * np.abs(J.T @ J).max())
    np.testing.assert_allclose(g[:n], J.T @ r0, atol=1e-7 * np.abs(g).max())


def test_vertices_outside_the_image_are_left_alone():
    """A sphere half out of the frame: its silhouette is cut at the image border, and the
    part beyond it gets no residual (the view cannot see it)."""
    camera = front_camera()
    ball = sphere(0.3)
    shifted = ball.vertices + np.array([1.2, 0.0, 0.0])  # centre at u = 640
    mask = render_silhouette(camera, shifted, ball.faces)
    assert mask[:, -1].any()  # cut by the right border
    fields = distance_fields([camera], [mask])
    bigger = shifted + 0.02 * ball.vertex_normals
    vertex, offset, _, _, _ = outside_residuals(fields, bigger, ball.vertex_normals)
    pixels = camera.project(bigger[vertex])[0]
    assert len(vertex) > 20
    assert np.all(pixels[:, 0] <= camera.width - 0.5)
    # Inside the image the inflation is still seen: 2 cm at 3 m is ~5 px.
    assert np.median(offset) == pytest.approx(0.02, abs=0.006)


def test_bad_silhouette_options_are_named(capsys):
    """Library and command line name the key of a bad silhouette-term setting."""
    from perfcap.cli import main
    from perfcap.errors import InputError

    with pytest.raises(InputError, match=r"^track\.lambda_s: must be finite and >= 0$"):
        tr.TrackOptions(lambda_s=-1.0)
    with pytest.raises(InputError, match=r"^track\.silhouette_px: must be > 0$"):
        tr.TrackOptions(silhouette_px=0.0)
    assert main(["track", "nowhere", "--frame", "1", "--set", "silhouette_px=0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        "perfcap: error: track.silhouette_px: 0 is less than or equal to the minimum of 0"
    )


def test_projection_jacobian_is_the_pinhole_derivative_and_follows_the_lens():
    """Without distortion, ``u = fx X / Z + cx`` differentiates in closed form; with a
    strong barrel lens, the derivative matches a finer difference of the projection."""
    rng = np.random.default_rng(4)
    points = rng.uniform(-0.6, 0.6, (200, 3))
    cam = front_camera()
    xc = cam.to_camera(points)
    depth = xc[:, 2]
    fx, fy = cam.K[0, 0], cam.K[1, 1]
    # d(X/Z)/dXc = (1/Z, 0, -X/Z^2), chained through Xc = R p + t.
    du = fx * (cam.R[0] / depth[:, None] - (xc[:, 0] / depth**2)[:, None] * cam.R[2])
    dv = fy * (cam.R[1] / depth[:, None] - (xc[:, 1] / depth**2)[:, None] * cam.R[2])
    jac = projection_jacobian(cam, points, depth)
    assert jac.shape == (200, 2, 3)
    np.testing.assert_allclose(jac, np.stack([du, dv], axis=1), rtol=1e-6, atol=1e-6)

    lens = front_camera(np.array([-0.3, 0.1, 0.0, 0.0, 0.0]))
    jac = projection_jacobian(lens, points, depth)
    h = 1e-6
    for a in range(3):
        step = np.zeros(3)
        step[a] = h
        fine = (lens.project(points + step)[0] - lens.project(points - step)[0]) / (2 * h)
        np.testing.assert_allclose(jac[:, :, a], fine, rtol=1e-5, atol=1e-3)
    # The lens bends the derivative: the pinhole's would be off by far more than that.
    assert np.abs(jac - np.stack([du, dv], axis=1)).max() > 10.0


def test_hull_consistent_silhouettes_lose_the_blobs_one_camera_alone_sees():
    """Four views of a body, blobs on one and holes in another: each silhouette without
    the pixels farther than a voxel from the hull's projection (the hull carved from
    all four) loses most of its blobs and, elsewhere, a pixel or two. The hole's tunnel
    through the hull removes nothing from the other views."""
    from perfcap.body import load_body
    from perfcap.hull import carve_hull
    from perfcap.render import add_blobs, add_holes
    from perfcap.silhouette import hull_consistent
    from perfcap.synth import make_rig

    body = load_body("average", "full")
    cameras = make_rig("ring", 4, 3.5, [1.0, 2.2], 640, 480, body.vertices)
    clean = [render_silhouette(c, body.vertices, body.faces) for c in cameras]
    rng = np.random.default_rng(0)
    noisy = [m.copy() for m in clean]
    noisy[0] = add_blobs(noisy[0], 4, 10.0, rng)
    noisy[1] = add_holes(noisy[1], 4, 6.0, rng)
    hull = carve_hull(cameras, noisy, frame=0)
    clean_hull = carve_hull(cameras, clean, frame=0)
    for camera, observed, true in zip(cameras, noisy, clean, strict=True):
        kept = hull_consistent(camera, observed, hull.vertices, hull.faces, hull.voxel_size)
        assert not np.any(kept & ~observed), camera.name
        # Measured: of the 683 blob pixels 90 are kept (where the other views' bodies
        # stand behind them); 0-2 pixels of the body are removed in each view.
        blob = observed & ~true
        assert np.count_nonzero(kept & blob) <= 0.25 * max(np.count_nonzero(blob), 1)
        assert np.count_nonzero(observed & true & ~kept) <= 6, camera.name
        # Clean silhouettes are consistent with their own hull.
        same = hull_consistent(camera, true, clean_hull.vertices, clean_hull.faces, 0.01)
        assert np.count_nonzero(true & ~same) <= 3, camera.name
    assert np.count_nonzero(noisy[0] & ~clean[0]) > 500  # the blobs are there to remove
