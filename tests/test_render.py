"""Tests of silhouette rendering, overlap error and the silhouette noise models."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.ndimage as ndi
import trimesh

from perfcap.cameras import Camera
from perfcap.errors import InputError
from perfcap.hull import winding
from perfcap.render import (
    NoiseConfig,
    add_blobs,
    add_holes,
    add_occluder,
    apply_noise,
    boundary_noise,
    distortion_valid_radius,
    face_planes,
    front_faces,
    occluder_box,
    overlap_error,
    rasterise_triangles,
    render_silhouette,
    render_silhouettes,
)

WIDTH, HEIGHT = 320, 240
DISTORTION = np.array([-0.28, 0.09, 0.002, -0.0015, -0.01])


def make_camera(dist: np.ndarray | None = None, focal: float = 400.0) -> Camera:
    """Camera at the origin looking along +z (world = camera frame)."""
    K = np.array([[focal, 0.0, 159.3], [0.0, focal * 1.01, 120.4], [0.0, 0.0, 1.0]])
    return Camera("test", WIDTH, HEIGHT, K, np.eye(3), np.zeros(3), dist)


@pytest.fixture(scope="module")
def icosphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=5, radius=0.3)


def sphere_radii(mesh: trimesh.Trimesh) -> tuple[float, float]:
    """Inscribed and circumscribed radii of a convex mesh centred at the origin."""
    planes = np.abs(np.einsum("ij,ij->i", mesh.face_normals, mesh.triangles[:, 0]))
    return float(planes.min()), float(np.linalg.norm(mesh.vertices, axis=1).max())


def analytic_sphere(camera: Camera, centre: np.ndarray, radius: float) -> np.ndarray:
    """Pixels whose centre's ray hits the sphere (independent of the rasteriser)."""
    v, u = np.mgrid[0 : camera.height, 0 : camera.width]
    origin, directions = camera.rays(np.column_stack([u.ravel(), v.ravel()]).astype(float))
    to_centre = centre - origin
    along = directions @ to_centre
    miss2 = to_centre @ to_centre - along**2
    hit = (along > 0) & (miss2 <= radius**2)
    return hit.reshape(camera.height, camera.width)


def disc_mask(shape=(HEIGHT, WIDTH), centre=(120, 160), radius=60.0) -> np.ndarray:
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]]
    return (v - centre[0]) ** 2 + (u - centre[1]) ** 2 <= radius**2


def distance_to_other_class(mask: np.ndarray) -> np.ndarray:
    """Euclidean distance from each pixel centre to the nearest centre of the other class."""
    return np.where(mask, ndi.distance_transform_edt(mask), ndi.distance_transform_edt(~mask))


# --- rendering --------------------------------------------------------------------------


def test_sphere_without_distortion_is_bracketed_by_inscribed_and_circumscribed_spheres(
    icosphere,
):
    # Exact for a pinhole: inscribed sphere inside the convex polyhedron inside the
    # circumscribed sphere, and projection preserves inclusion.
    camera = make_camera()
    centre = np.array([0.25, -0.1, 3.0])
    r_in, r_out = sphere_radii(icosphere)
    mask = render_silhouette(camera, icosphere.vertices + centre, icosphere.faces)
    inner = analytic_sphere(camera, centre, r_in * (1 - 1e-9))
    outer = analytic_sphere(camera, centre, r_out * (1 + 1e-9))
    assert inner.sum() > 4_000  # about pi 40^2 pixels
    assert np.all(mask[inner])
    assert not np.any(mask[~outer])


def test_sphere_with_distortion_matches_analytic_within_a_pixel(icosphere):
    # Off-centre, where distortion moves the sphere by many pixels; straight edges between
    # distorted vertices only blur the boundary by far less than a pixel.
    camera = make_camera(DISTORTION)
    centre = np.array([-0.75, 0.5, 3.0])
    r_in, r_out = sphere_radii(icosphere)
    mask = render_silhouette(camera, icosphere.vertices + centre, icosphere.faces)
    must_fg = ndi.binary_erosion(analytic_sphere(camera, centre, r_in))
    must_bg = ndi.binary_erosion(~analytic_sphere(camera, centre, r_out))
    assert must_fg.sum() > 3_000
    assert np.all(mask[must_fg])
    assert not np.any(mask[must_bg])
    undistorted = render_silhouette(make_camera(), icosphere.vertices + centre, icosphere.faces)
    assert overlap_error(undistorted, mask) > 5.0  # distortion really was applied


def test_partially_off_image_sphere_is_clipped_correctly(icosphere):
    camera = make_camera(DISTORTION)
    centre = np.array([-1.2, -0.9, 3.0])  # projects near the top-left corner
    r_in, r_out = sphere_radii(icosphere)
    mask = render_silhouette(camera, icosphere.vertices + centre, icosphere.faces)
    must_fg = ndi.binary_erosion(analytic_sphere(camera, centre, r_in), border_value=1)
    must_bg = ndi.binary_erosion(~analytic_sphere(camera, centre, r_out), border_value=1)
    assert 0 < must_fg.sum() < 0.9 * np.pi * (400 * 0.1) ** 2  # clipped, not empty
    assert np.all(mask[must_fg])
    assert not np.any(mask[must_bg])


def pixel_triangle(camera: Camera, pixels: np.ndarray, depth: float = 2.0) -> np.ndarray:
    """World vertices at ``depth`` that project to the given undistorted pixels."""
    rays = np.linalg.solve(camera.K, np.column_stack([pixels, np.ones(len(pixels))]).T).T
    return rays * depth


def test_single_triangle_follows_the_pixel_centre_rule():
    # Corners (1.5, 1.5), (8.7, 1.5), (1.5, 8.7): centres strictly inside are the integer
    # (u, v) with u >= 2, v >= 2, u + v <= 10 (the hypotenuse is u + v = 10.2); every
    # other centre is at least 0.2 px outside. 7 + 6 + ... + 1 = 28 pixels.
    camera = make_camera()
    corners = np.array([[1.5, 1.5], [8.7, 1.5], [1.5, 8.7]])
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH]
    expected = (u >= 2) & (v >= 2) & (u + v <= 10)
    for order in ([0, 1, 2], [0, 2, 1]):  # both windings
        mask = render_silhouette(camera, pixel_triangle(camera, corners), np.array([order]))
        assert mask.sum() == 28
        np.testing.assert_array_equal(mask, expected)


def test_single_triangle_clipped_at_the_left_image_border():
    # Shifted 5 px left: hypotenuse u + v = 5.2, so u = 0..3, v = 2..5-u: 4+3+2+1 = 10.
    camera = make_camera()
    corners = np.array([[-3.5, 1.5], [3.7, 1.5], [-3.5, 8.7]])
    mask = render_silhouette(camera, pixel_triangle(camera, corners), np.array([[0, 1, 2]]))
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH]
    np.testing.assert_array_equal(mask, (v >= 2) & (u + v <= 5))


def test_rasteriser_matches_brute_force_and_has_no_cracks():
    rng = np.random.default_rng(3)
    height, width = 30, 40
    v, u = np.mgrid[0:height, 0:width].astype(float)
    triangles = rng.uniform(-8, 48, (40, 3, 2))
    expected = np.zeros((height, width), dtype=bool)
    for tri in triangles:
        (du1, dv1), (du2, dv2) = tri[1] - tri[0], tri[2] - tri[0]
        area = du1 * dv2 - du2 * dv1
        inside = np.ones_like(expected)
        for e in range(3):
            a, b = tri[e], tri[(e + 1) % 3]
            inside &= np.sign(area) * ((b[0] - a[0]) * (v - a[1]) - (b[1] - a[1]) * (u - a[0])) >= 0
        expected |= inside
    np.testing.assert_array_equal(rasterise_triangles(triangles, height, width), expected)
    # A fan of triangles on a quarter-pixel lattice (many edges through pixel centres)
    # that tiles the whole image must leave no pixel uncovered.
    centre = np.array([17.25, 11.5])
    ring = np.array([[-2, -2], [20.5, -2], [45, -2], [45, 15.25], [45, 35], [10, 35], [-2, 35]])
    ring = np.vstack([ring, ring[:1]])
    fan = np.stack([np.broadcast_to(centre, (len(ring) - 1, 2)), ring[:-1], ring[1:]], axis=1)
    assert rasterise_triangles(fan, height, width).all()


def test_winding_tells_closed_outward_inward_and_open_meshes(icosphere):
    v, f = icosphere.vertices, icosphere.faces
    assert winding(v, f) == 1
    assert winding(v, f[:, ::-1]) == -1
    assert winding(v, f[1:]) == 0  # a hole
    mixed = f.copy()
    mixed[0] = mixed[0, ::-1]  # one triangle wound the other way
    assert winding(v, mixed) == 0


def test_front_faces_draw_the_same_silhouette_as_all_faces():
    """A closed, non-convex surface (the built-in body, arms and legs overlapping in
    views from the side) renders the same from its camera-facing triangles alone."""
    from perfcap.body import load_body

    track = load_body("average", "track")
    vertices, faces = track.vertices, track.faces
    sign = winding(vertices, faces)
    assert sign == 1
    centre = vertices.mean(axis=0)
    for angle in np.linspace(0.0, 2 * np.pi, 5, endpoint=False):
        eye = centre + 3.0 * np.array([np.sin(angle), 0.2, np.cos(angle)])
        forward = (centre - eye) / np.linalg.norm(centre - eye)
        right = np.cross(forward, [0.0, 1.0, 0.0])
        right /= np.linalg.norm(right)
        R = np.stack([right, np.cross(forward, right), forward])
        camera = Camera("c", WIDTH, HEIGHT, make_camera().K, R, -R @ eye)
        front = front_faces(camera, face_planes(vertices, faces), sign)
        assert 0.3 < front.mean() < 0.7
        full = render_silhouette(camera, vertices, faces)
        assert full.sum() > 2000
        assert np.array_equal(render_silhouette(camera, vertices, faces[front]), full)
        assert np.array_equal(render_silhouette(camera, vertices, faces[::-1][front[::-1]]), full)


def test_mesh_behind_camera_renders_empty(icosphere):
    camera = make_camera()
    mask = render_silhouette(camera, icosphere.vertices + [0.0, 0.0, -3.0], icosphere.faces)
    assert mask.shape == (HEIGHT, WIDTH)
    assert not mask.any()


def test_triangles_crossing_the_near_plane_are_dropped_without_crashing(icosphere):
    camera = make_camera(DISTORTION)
    mask = render_silhouette(camera, icosphere.vertices * 10.0, icosphere.faces)  # camera inside
    assert mask.shape == (HEIGHT, WIDTH)
    straddling = [[-1.0, 0.0, -1.0], [1.0, 0.0, -1.0], [0.0, 0.1, 5.0]]
    assert not render_silhouette(camera, np.array(straddling), np.array([[0, 1, 2]])).any()


def test_distortion_fold_does_not_map_far_triangles_into_the_image():
    dist = np.array([-0.5, 0.0, 0.0, 0.0, 0.0])
    assert distortion_valid_radius(dist) == pytest.approx(np.sqrt(1 / 1.5))
    assert distortion_valid_radius(np.zeros(5)) == np.inf
    camera = make_camera(dist)
    # Normalised radius 1.5 would fold to r_d = 1.5 (1 - 0.5 * 2.25) < 0: inside the image.
    far = np.array([[1.42, 0.0, 1.0], [1.5, 0.0, 1.0], [1.46, 0.05, 1.0]])
    folded = camera.project(far)[0]
    assert np.all((folded >= 0) & (folded < [WIDTH, HEIGHT]))  # the raw model folds them in
    assert not render_silhouette(camera, far, np.array([[0, 1, 2]])).any()


def test_render_silhouettes_and_empty_meshes(icosphere):
    cams = [make_camera(), make_camera(DISTORTION)]
    masks = render_silhouettes(cams, icosphere.vertices + [0, 0, 3.0], icosphere.faces)
    assert len(masks) == 2 and all(m.shape == (HEIGHT, WIDTH) and m.any() for m in masks)
    assert not render_silhouette(cams[0], np.zeros((0, 3)), np.zeros((0, 3), int)).any()
    with pytest.raises(ValueError, match="faces"):
        render_silhouette(cams[0], icosphere.vertices, icosphere.faces + len(icosphere.vertices))


# --- overlap error ----------------------------------------------------------------------


def test_overlap_error_on_known_masks():
    observed = np.zeros((4, 5), dtype=bool)
    observed[1, :] = True  # 5 pixels
    observed[2, :] = True  # 10 pixels
    rendered = observed.copy()
    rendered[1, :2] = False  # 2 missed
    rendered[3, :2] = True  # 2 extra
    assert overlap_error(rendered, observed) == pytest.approx(40.0)
    assert overlap_error(observed, observed) == 0.0
    assert np.isnan(overlap_error(rendered, np.zeros_like(observed)))
    with pytest.raises(ValueError):
        overlap_error(rendered, observed[:, :4])


# --- noise models -----------------------------------------------------------------------


def test_strength_zero_is_identity():
    mask = disc_mask()
    rng = np.random.default_rng(0)
    for noisy in (
        boundary_noise(mask, 0.0, rng),
        add_holes(mask, 0, 5.0, rng),
        add_holes(mask, 3, 0.0, rng),
        add_blobs(mask, 0, 5.0, rng),
        add_occluder(mask, 0.0, rng),
        *apply_noise([mask, mask], NoiseConfig(), frame=4),
    ):
        np.testing.assert_array_equal(noisy, mask)


def test_holes_only_remove_pixels_inside():
    mask = disc_mask()
    holed = add_holes(mask, 5, 6.0, np.random.default_rng(1))
    assert not np.any(holed & ~mask)
    assert 5 <= (mask & ~holed).sum() <= 5 * np.pi * 7**2


def test_blobs_only_add_pixels_near_the_silhouette():
    mask = disc_mask(radius=30.0)
    radius, margin = 5.0, 3.0
    blobbed = add_blobs(mask, 6, radius, np.random.default_rng(2), margin_radii=margin)
    added = blobbed & ~mask
    assert np.all(blobbed[mask]) and added.sum() >= 6
    # Within the bounding box grown by margin radii plus one blob radius.
    reach = 30 + margin * radius + radius + 1
    v, u = np.nonzero(added)
    assert np.all(np.abs(v - 120) <= reach) and np.all(np.abs(u - 160) <= reach)


def test_boundary_noise_changes_only_pixels_near_the_boundary():
    mask = disc_mask()
    pixels = 3.0
    noisy = boundary_noise(mask, pixels, np.random.default_rng(4), correlation_px=10.0)
    changed = noisy != mask
    assert np.all(distance_to_other_class(mask)[changed] <= pixels + 0.5)
    assert (noisy & ~mask).sum() > 50 and (mask & ~noisy).sum() > 50  # dilates and erodes
    again = boundary_noise(mask, pixels, np.random.default_rng(4), correlation_px=10.0)
    np.testing.assert_array_equal(noisy, again)


def test_occluder_is_static_across_frames_and_inside_the_image():
    full = np.ones((HEIGHT, WIDTH), dtype=bool)
    config = NoiseConfig(occluder_fraction=0.25, occluder_views=(1,), seed=7)
    frame_a = apply_noise([full, full], config, frame=3)
    frame_b = apply_noise([full, full], config, frame=11)
    np.testing.assert_array_equal(frame_a[0], full)  # view 0 has no occluder
    np.testing.assert_array_equal(frame_a[1], frame_b[1])
    assert (~frame_a[1]).sum() == 60 * 80
    v0, v1, u0, u1 = occluder_box((HEIGHT, WIDTH), 0.25, np.random.default_rng(0))
    assert 0 <= v0 < v1 <= HEIGHT and 0 <= u0 < u1 <= WIDTH


def test_apply_noise_is_reproducible_per_seed_frame_and_camera():
    masks = [disc_mask(), disc_mask(centre=(100, 150), radius=50.0), disc_mask()]
    config = NoiseConfig(
        boundary_px=2.0, holes=3, hole_radius_px=5.0, blobs=2, dropped_views=(2,), seed=5
    )
    first = apply_noise(masks, config, frame=8)
    again = apply_noise(masks, config, frame=8)
    other_frame = apply_noise(masks, config, frame=9)
    other_seed = apply_noise(masks, config, frame=8, rng_seed=6)
    assert first[2] is None and len(first) == 3
    for a, b in zip(first[:2], again[:2], strict=True):
        np.testing.assert_array_equal(a, b)
    assert np.any(first[0] != other_frame[0])
    assert np.any(first[0] != other_seed[0])
    # Same mask in views 0 and 2 would get different noise: cameras have their own streams.
    not_dropped = apply_noise(masks, NoiseConfig(boundary_px=2.0, seed=5), frame=8)
    assert np.any(not_dropped[0] != not_dropped[2])


def test_noise_config_rejects_bad_values():
    with pytest.raises(InputError, match="noise.boundary_px"):
        NoiseConfig(boundary_px=-1.0)
    with pytest.raises(InputError, match="noise.holes"):
        NoiseConfig(holes=1.5)
    with pytest.raises(InputError, match="noise.occluder_fraction"):
        NoiseConfig(occluder_fraction=1.5)
    assert NoiseConfig(dropped_views=[1, 2]).dropped_views == (1, 2)
