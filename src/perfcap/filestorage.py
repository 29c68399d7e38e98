"""Camera calibrations in OpenCV FileStorage files (XML or YAML).

Two conventions are read, both world-to-camera (``x_cam = R @ X + t``, the OpenCV one):

* one file per camera, as ``cv2.calibrateCamera`` results are usually saved: the camera
  matrix, the distortion, the rotation as a Rodrigues vector or a 3x3 matrix and the
  translation, under any of the names in :data:`FIELD_NAMES`; ``image_width`` and
  ``image_height``, when present, are checked against the images;
* EasyMocap's pair ``intri.yml`` (``names``, ``K_<cam>``, ``dist_<cam>``) and
  ``extri.yml`` (``R_<cam>`` as a vector or ``Rot_<cam>`` as a matrix, ``T_<cam>``).

Translations are converted to metres with a ``units`` setting (a checkerboard measured
in millimetres gives millimetres). OpenCV's own reader parses the files; this module
only finds the fields and names what is missing.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from perfcap.cameras import Camera, check_calibration
from perfcap.errors import InputError

#: Length units of a calibration's translations, in metres.
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}

#: Accepted node names of each field of a one-camera file, in the order tried.
FIELD_NAMES = {
    "K": ("camera_matrix", "cameraMatrix", "CameraMatrix", "intrinsic", "K"),
    "dist": (
        "distortion_coefficients",
        "dist_coeffs",
        "distCoeffs",
        "DistortionCoeffs",
        "distortion",
        "dist",
        "D",
    ),
    "rotation": (
        "rotation_vectors",
        "rotation_vector",
        "rvec",
        "rvecs",
        "rotation_matrix",
        "rotation",
        "R",
    ),
    "translation": (
        "translation_vectors",
        "translation_vector",
        "tvec",
        "tvecs",
        "translation",
        "T",
        "t",
    ),
}

#: Extensions of FileStorage files.
EXTENSIONS = (".xml", ".yml", ".yaml")


def open_storage(path: str | Path) -> cv2.FileStorage:
    """Open a FileStorage file for reading.

    Raises
    ------
    InputError
        The file is missing or OpenCV cannot parse it.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: calibration file not found")
    try:
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # OpenCV's parser raises either
        reason = str(exc).strip().splitlines()[-1] if str(exc).strip() else "parse error"
        raise InputError(f"{path}: not a readable OpenCV FileStorage file ({reason})") from None
    if not storage.isOpened():
        raise InputError(f"{path}: not a readable OpenCV FileStorage file")
    return storage


def read_matrix(storage: cv2.FileStorage, key: str, path: Path) -> np.ndarray | None:
    """A matrix or a numeric sequence stored under ``key``, or None when absent.

    Returns
    -------
    (rows, cols) float or None
    """
    node = storage.getNode(key)
    if node.empty() or node.isNone():
        return None
    if node.isSeq():
        values = [node.at(i).real() for i in range(node.size())]
        return np.asarray(values, dtype=np.float64).reshape(-1, 1)
    if node.isReal() or node.isInt():
        return np.asarray([[node.real()]], dtype=np.float64)
    matrix = node.mat()
    if matrix is None:
        raise InputError(f"{path}: {key} is not a matrix")
    return np.asarray(matrix, dtype=np.float64)


def rotation_from(value: np.ndarray, key: str, path: Path) -> np.ndarray:
    """A rotation matrix from a Rodrigues vector (3 values) or a 3x3 matrix.

    Returns
    -------
    (3, 3) float
    """
    if value.size == 3:
        R, _ = cv2.Rodrigues(value.reshape(3, 1))
        return R
    if value.size == 9:
        return value.reshape(3, 3)
    raise InputError(
        f"{path}: {key} must be a rotation vector (3 values) or a 3x3 matrix, "
        f"got {value.size} values"
    )


def _field(storage: cv2.FileStorage, field: str, path: Path, required: bool) -> tuple:
    for key in FIELD_NAMES[field]:
        value = read_matrix(storage, key, path)
        if value is not None:
            return key, value
    if required:
        raise InputError(f"{path}: no {field} field (looked for {', '.join(FIELD_NAMES[field])})")
    return None, None


def _distortion(value: np.ndarray | None, key: str, path: Path) -> np.ndarray:
    """OpenCV's ``[k1, k2, p1, p2, k3]`` from 0, 4, 5 or more coefficients."""
    if value is None:
        return np.zeros(5)
    coefficients = value.reshape(-1)
    if np.any(coefficients[5:] != 0):
        raise InputError(
            f"{path}: {key} has {coefficients.size} coefficients; only the "
            "radial-tangential model [k1, k2, p1, p2, k3] is supported"
        )
    out = np.zeros(5)
    out[: min(5, coefficients.size)] = coefficients[:5]
    return out


def _metres(units: str) -> float:
    if units not in UNITS:
        raise InputError(f"units must be one of {', '.join(UNITS)}, got {units!r}")
    return UNITS[units]


def _check_size(storage: cv2.FileStorage, path: Path, width: int, height: int) -> None:
    """Compare ``image_width``/``image_height`` (when stored) with the images."""
    stored = []
    for key in ("image_width", "image_height"):
        node = storage.getNode(key)
        stored.append(None if node.empty() or node.isNone() else int(node.real()))
    if None in stored:
        return
    if tuple(stored) != (width, height):
        raise InputError(
            f"{path}: calibrated for {stored[0]}x{stored[1]} images, the take is {width}x{height}"
        )


def read_camera(path: str | Path, name: str, width: int, height: int, units: str = "m") -> Camera:
    """One camera from its own FileStorage file.

    Parameters
    ----------
    path : path-like
        The ``.xml``, ``.yml`` or ``.yaml`` file.
    name : str
        Camera name.
    width, height : int
        Size of the camera's images, pixels.
    units : {'m', 'cm', 'mm'}
        Units of the stored translation.

    Returns
    -------
    Camera
        With the translation in metres.

    Raises
    ------
    InputError
        Naming the file and the field that is missing or malformed.
    """
    path = Path(path)
    scale = _metres(units)
    storage = open_storage(path)
    try:
        _, K = _field(storage, "K", path, required=True)
        dist_key, dist = _field(storage, "dist", path, required=False)
        rot_key, rotation = _field(storage, "rotation", path, required=True)
        t_key, t = _field(storage, "translation", path, required=True)
        _check_size(storage, path, width, height)
    finally:
        storage.release()
    if K.size != 9:
        raise InputError(f"{path}: the camera matrix must be 3x3, got {K.size} values")
    if t.size != 3:
        raise InputError(f"{path}: {t_key} must have 3 values, got {t.size}")
    R = rotation_from(rotation, rot_key, path)
    return _camera(
        path, name, width, height, K, R, t.reshape(3) * scale, _distortion(dist, dist_key, path)
    )


def _camera(path, name, width, height, K, R, t, dist) -> Camera:
    try:
        check_calibration(name, width, height, K.reshape(3, 3), R, t, dist)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None
    return Camera(name=name, width=width, height=height, K=K, R=R, t=t, dist=dist)


def easymocap_names(intri: str | Path) -> list[str]:
    """The camera names listed in an EasyMocap ``intri.yml`` (its ``names`` sequence)."""
    intri = Path(intri)
    storage = open_storage(intri)
    try:
        node = storage.getNode("names")
        if node.empty() or not node.isSeq():
            raise InputError(f"{intri}: no names sequence (the cameras' names)")
        return [node.at(i).string() for i in range(node.size())]
    finally:
        storage.release()


def read_easymocap(
    intri: str | Path,
    extri: str | Path,
    sizes: dict[str, tuple[int, int]],
    units: str = "m",
) -> list[Camera]:
    """Cameras from EasyMocap's ``intri.yml`` and ``extri.yml``.

    Parameters
    ----------
    intri, extri : path-like
        The two files.
    sizes : dict of str to (width, height)
        Image size of each camera to read, pixels; the order of the result.
    units : {'m', 'cm', 'mm'}
        Units of the ``T_<cam>`` translations.

    Returns
    -------
    list of Camera
    """
    intri, extri = Path(intri), Path(extri)
    scale = _metres(units)
    listed = easymocap_names(intri)
    intrinsics = open_storage(intri)
    extrinsics = open_storage(extri)
    cameras = []
    try:
        for name, (width, height) in sizes.items():
            if name not in listed:
                raise InputError(f"{intri}: camera {name} is not in names ({', '.join(listed)})")
            K = read_matrix(intrinsics, f"K_{name}", intri)
            if K is None or K.size != 9:
                raise InputError(f"{intri}: K_{name} missing or not 3x3")
            dist = _distortion(
                read_matrix(intrinsics, f"dist_{name}", intri), f"dist_{name}", intri
            )
            matrix = read_matrix(extrinsics, f"Rot_{name}", extri)
            vector = read_matrix(extrinsics, f"R_{name}", extri)
            if matrix is None and vector is None:
                raise InputError(f"{extri}: neither Rot_{name} nor R_{name} (rotation of {name})")
            R = (
                rotation_from(matrix, f"Rot_{name}", extri)
                if matrix is not None
                else rotation_from(vector, f"R_{name}", extri)
            )
            t = read_matrix(extrinsics, f"T_{name}", extri)
            if t is None or t.size != 3:
                raise InputError(f"{extri}: T_{name} missing or not 3 values")
            cameras.append(_camera(extri, name, width, height, K, R, t.reshape(3) * scale, dist))
    finally:
        intrinsics.release()
        extrinsics.release()
    return cameras


def write_camera(path: str | Path, camera: Camera, units: str = "m") -> None:
    """Write one camera as a one-camera FileStorage file (for tests and conversions).

    Parameters
    ----------
    path : path-like
        ``.xml`` or ``.yml``.
    camera : Camera
    units : {'m', 'cm', 'mm'}
        Units to store the translation in.
    """
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    storage.write("image_width", int(camera.width))
    storage.write("image_height", int(camera.height))
    storage.write("camera_matrix", camera.K)
    storage.write("distortion_coefficients", camera.dist.reshape(1, 5))
    storage.write("rotation_vectors", cv2.Rodrigues(camera.R)[0])
    storage.write("translation_vectors", (camera.t / _metres(units)).reshape(3, 1))
    storage.release()
