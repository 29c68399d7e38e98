"""Cameras: projection against OpenCV, P-matrix splitting, validation errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import random_rotation

from perfcap.cameras import Camera, from_projection_matrix
from perfcap.errors import InputError


def make_camera(rng: np.random.Generator, dist: np.ndarray | None = None) -> Camera:
    K = np.array([[800.0, 0.7, 330.0], [0.0, 790.0, 245.0], [0.0, 0.0, 1.0]])
    R = random_rotation(rng)
    t = np.array([0.1, -0.2, 3.0])
    return Camera("cam0", 640, 480, K, R, t, dist)


def points_in_front(camera: Camera, rng: np.random.Generator, n: int = 500) -> np.ndarray:
    """World points spread over the field of view, 1.5-5 m deep."""
    pix = rng.uniform([0, 0], [camera.width, camera.height], size=(n, 2))
    origin, d = camera.rays(pix)
    return origin + d * rng.uniform(1.5, 5.0, size=(n, 1))


@pytest.mark.parametrize(
    "dist",
    [np.zeros(5), np.array([-0.28, 0.09, 0.001, -0.0015, -0.012]), np.array([0.1, -0.05, 0, 0, 0])],
)
def test_project_matches_opencv(dist):
    rng = np.random.default_rng(1)
    cam = make_camera(rng, dist)
    pts = rng.uniform(-1, 1, size=(400, 3)) @ cam.R + cam.centre + 3.0 * cam.R[2]
    ours, depth = cam.project(pts)
    # OpenCV ignores skew in K, so compare with a skew-free copy of the camera.
    K = cam.K.copy()
    K[0, 1] = 0.0
    cam0 = Camera("cam0", 640, 480, K, cam.R, cam.t, dist)
    ours0, _ = cam0.project(pts)
    rvec, _ = cv2.Rodrigues(cam.R)
    ref, _ = cv2.projectPoints(pts, rvec, cam.t, K, dist)
    np.testing.assert_allclose(ours0, ref.reshape(-1, 2), atol=1e-6)
    np.testing.assert_allclose(depth, (pts @ cam.R.T + cam.t)[:, 2])
    # Skew shifts u by K[0,1] * y_normalised, nothing else.
    assert np.abs(ours[:, 1] - ours0[:, 1]).max() < 1e-9


@pytest.mark.parametrize("dist", [np.zeros(5), np.array([-0.3, 0.1, 0.002, -0.001, -0.02])])
def test_rays_invert_project(dist):
    rng = np.random.default_rng(2)
    cam = make_camera(rng, dist)
    pix = rng.uniform([0, 0], [640, 480], size=(300, 2))
    origin, d = cam.rays(pix)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    back, depth = cam.project(origin + 2.5 * d)
    assert np.all(depth > 0)
    np.testing.assert_allclose(back, pix, atol=1e-8)


def test_projection_matrix_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        cam = make_camera(rng)
        K = cam.K * rng.uniform(0.5, 2.0)
        K[2, 2] = 1.0
        cam = Camera("c", 640, 480, K, cam.R, rng.normal(size=3), None)
        scale = rng.uniform(-5, 5)
        back, residual = from_projection_matrix(scale * cam.projection_matrix, 640, 480, "c")
        np.testing.assert_allclose(back.K, cam.K, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(back.R, cam.R, atol=1e-9)
        np.testing.assert_allclose(back.t, cam.t, atol=1e-9)
        assert residual < 1e-12
        assert back.K[0, 0] > 0 and back.K[1, 1] > 0
        assert np.linalg.det(back.R) == pytest.approx(1.0)


def test_centre_is_null_space_of_projection():
    cam = make_camera(np.random.default_rng(4))
    np.testing.assert_allclose(cam.projection_matrix @ np.append(cam.centre, 1.0), 0, atol=1e-9)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"K": [[np.nan, 0, 1], [0, 1, 1], [0, 0, 1]]}, "camera cam0: K has non-finite values"),
        ({"K": [[-800, 0, 1], [0, 800, 1], [0, 0, 1]]}, "camera cam0: focal lengths must be"),
        ({"R": np.diag([1.0, 1.0, -1.0])}, "camera cam0: R is not a rotation"),
        ({"R": 1.01 * np.eye(3)}, "camera cam0: R is not a rotation"),
        ({"t": [0.0, np.inf, 1.0]}, "camera cam0: t has non-finite values"),
        ({"width": 0}, "camera cam0: width must be a positive integer"),
        ({"dist": [0.1, 0.0, 0.0]}, "camera cam0: dist must have shape (5,)"),
    ],
)
def test_validation_names_camera(change, message):
    base = make_camera(np.random.default_rng(5)).to_dict()
    base.update(change)
    cam = Camera(
        base["name"], base["width"], base["height"], base["K"], base["R"], base["t"], base["dist"]
    )
    with pytest.raises(InputError) as err:
        cam.validate()
    assert str(err.value).startswith(message)
    assert "\n" not in str(err.value)


def test_projection_matrix_errors():
    with pytest.raises(InputError, match="camera c1: projection matrix must be 3x4"):
        from_projection_matrix(np.eye(3), 10, 10, "c1")
    with pytest.raises(InputError, match="camera c1: projection matrix has non-finite"):
        from_projection_matrix(np.full((3, 4), np.nan), 10, 10, "c1")
    with pytest.raises(InputError, match="camera c1: projection matrix is singular"):
        from_projection_matrix(np.zeros((3, 4)), 10, 10, "c1")
