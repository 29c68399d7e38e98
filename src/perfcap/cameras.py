"""Calibrated pinhole cameras with OpenCV radial-tangential distortion.

Convention (docs/conventions.md, "Conventions"): ``x_cam = R @ X + t``; normalised coordinates
``(x/z, y/z)`` are distorted with ``[k1, k2, p1, p2, k3]`` and mapped by ``K``.
Pixel ``(u, v)`` has its centre at integer coordinates, ``u`` right, ``v`` down.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from perfcap.errors import InputError

ROTATION_TOLERANCE = 1e-5
"""Largest accepted ``|R R^T - I|`` entry and ``|det R - 1|``."""


@dataclass(frozen=True)
class Camera:
    """One calibrated view.

    Attributes
    ----------
    name : str
        Camera name, used in file paths and error messages.
    width, height : int
        Image size in pixels.
    K : (3, 3) float
        Intrinsic matrix (upper triangular, ``K[2] == [0, 0, 1]``).
    R : (3, 3) float
        World-to-camera rotation.
    t : (3,) float, metres
        World-to-camera translation.
    dist : (5,) float
        OpenCV distortion ``[k1, k2, p1, p2, k3]``; zeros for none.
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", np.asarray(self.K, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "R", np.asarray(self.R, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "t", np.asarray(self.t, dtype=np.float64).reshape(3))
        dist = np.zeros(5) if self.dist is None else np.asarray(self.dist, dtype=np.float64)
        object.__setattr__(self, "dist", dist.reshape(-1))

    @property
    def centre(self) -> np.ndarray:
        """Optical centre in world coordinates, ``(3,)`` metres."""
        return -self.R.T @ self.t

    @property
    def has_distortion(self) -> bool:
        """Whether any distortion coefficient is non-zero."""
        return bool(np.any(self.dist != 0.0))

    @property
    def projection_matrix(self) -> np.ndarray:
        """The undistorted ``(3, 4)`` projection ``K [R | t]``."""
        return self.K @ np.column_stack([self.R, self.t])

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points to camera coordinates.

        Parameters
        ----------
        points : (n, 3) float, metres

        Returns
        -------
        (n, 3) float, metres
        """
        return np.asarray(points, dtype=np.float64) @ self.R.T + self.t

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points to pixels.

        Parameters
        ----------
        points : (n, 3) float, metres
            World points.

        Returns
        -------
        pixels : (n, 2) float
            ``(u, v)`` pixel coordinates (meaningless where ``depth <= 0``).
        depth : (n,) float, metres
            Depth along the optical axis; points behind the camera have
            ``depth <= 0``.
        """
        xc = self.to_camera(points)
        depth = xc[:, 2]
        safe = np.where(np.abs(depth) > 1e-12, depth, 1e-12)
        xn = xc[:, :2] / safe[:, None]
        if self.has_distortion:
            xn = distort(xn, self.dist)
        return normalised_to_pixels(xn, self.K), depth

    def rays(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Back-project pixels to world rays.

        Parameters
        ----------
        pixels : (n, 2) float
            ``(u, v)`` pixel coordinates.

        Returns
        -------
        origin : (3,) float, metres
            The camera centre, shared by all rays.
        directions : (n, 3) float
            Unit ray directions in world coordinates.
        """
        xn = pixels_to_normalised(np.asarray(pixels, dtype=np.float64), self.K)
        if self.has_distortion:
            xn = undistort(xn, self.dist)
        d_cam = np.column_stack([xn, np.ones(len(xn))])
        d = d_cam @ self.R  # R^T @ d_cam for each row
        return self.centre, d / np.linalg.norm(d, axis=1, keepdims=True)

    def validate(self) -> None:
        """Raise :class:`InputError` naming this camera if its calibration is unusable."""
        check_calibration(self.name, self.width, self.height, self.K, self.R, self.t, self.dist)

    def to_dict(self) -> dict:
        """The camera as the JSON object of ``cameras.json``."""
        return {
            "name": self.name,
            "width": int(self.width),
            "height": int(self.height),
            "K": self.K.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "dist": self.dist.tolist(),
        }


def crop_camera(camera: Camera, x0: int, y0: int, x1: int, y1: int) -> Camera:
    """The camera whose image is the pixels ``[x0, x1) x [y0, y1)`` of ``camera``'s.

    Parameters
    ----------
    camera : Camera
    x0, y0, x1, y1 : int
        Crop, pixels.

    Returns
    -------
    Camera
        Same pose and lens (distortion applies before the intrinsics), principal point
        shifted by ``(x0, y0)``.
    """
    K = np.array(camera.K, dtype=np.float64)
    K[0, 2] -= x0
    K[1, 2] -= y0
    return replace(camera, K=K, width=int(x1 - x0), height=int(y1 - y0))


def normalised_to_pixels(xn: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Apply the intrinsic matrix (including skew) to normalised coordinates.

    Parameters
    ----------
    xn : (n, 2) float
        Normalised (distorted) image coordinates.
    K : (3, 3) float
        Intrinsic matrix.

    Returns
    -------
    (n, 2) float, pixels
    """
    u = K[0, 0] * xn[:, 0] + K[0, 1] * xn[:, 1] + K[0, 2]
    v = K[1, 1] * xn[:, 1] + K[1, 2]
    return np.column_stack([u, v])


def pixels_to_normalised(pixels: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Invert :func:`normalised_to_pixels`.

    Parameters
    ----------
    pixels : (n, 2) float
    K : (3, 3) float

    Returns
    -------
    (n, 2) float
        Normalised (still distorted) coordinates.
    """
    y = (pixels[:, 1] - K[1, 2]) / K[1, 1]
    x = (pixels[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.column_stack([x, y])


def distort(xn: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Apply OpenCV's radial-tangential distortion to normalised coordinates.

    Parameters
    ----------
    xn : (n, 2) float
        Ideal normalised coordinates.
    dist : (5,) float
        ``[k1, k2, p1, p2, k3]``.

    Returns
    -------
    (n, 2) float
        Distorted normalised coordinates.
    """
    k1, k2, p1, p2, k3 = dist
    x, y = xn[:, 0], xn[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.column_stack([xd, yd])


def undistort(xd: np.ndarray, dist: np.ndarray, iterations: int = 20) -> np.ndarray:
    """Invert :func:`distort` by Newton iterations on the distortion map.

    Fixed-point iteration (OpenCV's ``undistortPoints`` default of 5 rounds)
    leaves errors of a tenth of a pixel near the image corners of wide lenses;
    Newton with the analytic Jacobian converges to machine precision.

    Parameters
    ----------
    xd : (n, 2) float
        Distorted normalised coordinates.
    dist : (5,) float
        ``[k1, k2, p1, p2, k3]``.
    iterations : int
        Newton steps.

    Returns
    -------
    (n, 2) float
        Ideal normalised coordinates.
    """
    k1, k2, p1, p2, k3 = dist
    x = xd.copy()
    for _ in range(iterations):
        px, py = x[:, 0], x[:, 1]
        r2 = px * px + py * py
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
        residual = distort(x, dist) - xd
        # Jacobian of the distortion map, per point.
        j00 = radial + 2 * px * px * dradial + 2 * p1 * py + 6 * p2 * px
        j01 = 2 * px * py * dradial + 2 * p1 * px + 2 * p2 * py
        j10 = 2 * px * py * dradial + 2 * p1 * px + 2 * p2 * py
        j11 = radial + 2 * py * py * dradial + 6 * p1 * py + 2 * p2 * px
        det = j00 * j11 - j01 * j10
        det = np.where(np.abs(det) > 1e-12, det, 1e-12)
        dx = (j11 * residual[:, 0] - j01 * residual[:, 1]) / det
        dy = (-j10 * residual[:, 0] + j00 * residual[:, 1]) / det
        x = x - np.column_stack([dx, dy])
        if np.max(np.abs(residual), initial=0.0) < 1e-14:
            break
    return x


def from_projection_matrix(
    P: np.ndarray, width: int, height: int, name: str = "camera"
) -> tuple[Camera, float]:
    """Split a 3x4 projection matrix into ``K``, ``R``, ``t`` by RQ decomposition.

    The result has positive focal lengths, ``det R = +1`` and ``K[2, 2] = 1``.

    Parameters
    ----------
    P : (3, 4) float
        Projection matrix mapping homogeneous world points to pixels, any scale.
    width, height : int
        Image size in pixels.
    name : str
        Camera name (for errors).

    Returns
    -------
    camera : Camera
        The camera, without distortion.
    residual : float
        ``|P - s K [R | t]| / |P|`` for the best scale ``s``: how far ``P`` is
        from a camera of this form (0 up to rounding for any finite camera).
    """
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (3, 4):
        raise InputError(f"camera {name}: projection matrix must be 3x4, got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise InputError(f"camera {name}: projection matrix has non-finite entries")
    M = P[:, :3]
    scale = np.abs(M).max()
    if scale == 0 or abs(np.linalg.det(M / scale)) < 1e-12:
        raise InputError(f"camera {name}: projection matrix is singular (left 3x3 block)")
    # P is defined up to scale, including sign: choose the sign that makes det(R) = +1.
    if np.linalg.det(M) < 0:
        P = -P
        M = -M
    # Imported here: opening a dataset of P matrices is the only use, and scipy.linalg
    # costs a frame check or hull job ~0.25 s to import.
    import scipy.linalg

    K, R = scipy.linalg.rq(M)
    signs = np.sign(np.diag(K))
    signs[signs == 0] = 1.0
    D = np.diag(signs)
    K = K @ D
    R = D @ R
    t = np.linalg.solve(K, P[:, 3])
    K = K / K[2, 2]
    camera = Camera(name=name, width=int(width), height=int(height), K=K, R=R, t=t)
    rebuilt = camera.projection_matrix
    scale = float(np.sum(P * rebuilt) / np.sum(rebuilt * rebuilt))
    residual = float(np.linalg.norm(P - scale * rebuilt) / np.linalg.norm(P))
    return camera, residual


def check_calibration(
    name: str,
    width: object,
    height: object,
    K: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    dist: np.ndarray | None,
) -> None:
    """Raise :class:`InputError` naming the camera if a calibration is unusable.

    Parameters
    ----------
    name : str
        Camera name.
    width, height : int
        Image size; positive integers.
    K : (3, 3) float
        Intrinsics with positive focal lengths and last row ``[0, 0, 1]``.
    R : (3, 3) float
        A rotation (orthonormal, determinant +1).
    t : (3,) float
        Translation.
    dist : (5,) float or None
        Distortion coefficients.
    """
    for label, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
            raise InputError(f"camera {name}: {label} must be a positive integer, got {value!r}")
    arrays = {"K": (K, (3, 3)), "R": (R, (3, 3)), "t": (t, (3,))}
    if dist is not None:
        arrays["dist"] = (dist, (5,))
    for label, (value, shape) in arrays.items():
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"camera {name}: {label} is not numeric") from None
        if arr.shape != shape:
            raise InputError(f"camera {name}: {label} must have shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise InputError(f"camera {name}: {label} has non-finite values")
    K = np.asarray(K, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(
            f"camera {name}: focal lengths must be positive, got fx={K[0, 0]:g}, fy={K[1, 1]:g}"
        )
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or abs(K[1, 0]) > 0 or abs(K[2, 0]) > 0:
        raise InputError(f"camera {name}: K must be upper triangular with last row [0, 0, 1]")
    ortho = np.abs(R @ R.T - np.eye(3)).max()
    det = np.linalg.det(R)
    if ortho > ROTATION_TOLERANCE or abs(det - 1.0) > ROTATION_TOLERANCE:
        raise InputError(
            f"camera {name}: R is not a rotation (|R R^T - I| = {ortho:.2g}, det = {det:.6g})"
        )
