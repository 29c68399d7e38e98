"""OpenCV FileStorage calibrations: one file per camera and EasyMocap's pair."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import random_rotation, shared_path

from perfcap.cameras import Camera
from perfcap.errors import InputError
from perfcap.filestorage import read_camera, read_easymocap, write_camera


def camera(seed: int = 0, name: str = "cam1") -> Camera:
    rng = np.random.default_rng(seed)
    K = np.array([[800.0, 0, 321.5], [0, 805.0, 238.0], [0, 0, 1]])
    dist = np.array([-0.3, 0.1, 1e-3, -2e-3, -0.02])
    return Camera(name, 640, 480, K, random_rotation(rng), rng.normal(0, 2, 3), dist)


@pytest.mark.parametrize("suffix", [".xml", ".yml"])
@pytest.mark.parametrize("units", ["m", "mm"])
def test_a_written_camera_reads_back_in_metres(tmp_path: Path, suffix: str, units: str):
    cam = camera()
    path = tmp_path / f"calibration{suffix}"
    write_camera(path, cam, units=units)
    back = read_camera(path, "cam1", 640, 480, units=units)
    np.testing.assert_allclose(back.K, cam.K)
    np.testing.assert_allclose(back.R, cam.R, atol=1e-12)
    np.testing.assert_allclose(back.t, cam.t, rtol=1e-12)
    np.testing.assert_allclose(back.dist, cam.dist)
    points = np.random.default_rng(1).normal(0, 1, (50, 3)) + cam.centre + 4 * cam.R[2]
    np.testing.assert_allclose(back.project(points)[0], cam.project(points)[0], atol=1e-9)


def write_fields(path: Path, **fields) -> Path:
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, value in fields.items():
        storage.write(key, value)
    storage.release()
    return path


def test_a_rotation_matrix_and_other_field_names_are_read(tmp_path: Path):
    cam = camera(3)
    path = write_fields(
        tmp_path / "cam.yml",
        cameraMatrix=cam.K,
        distCoeffs=cam.dist[:4].reshape(1, 4),
        R=cam.R,
        T=cam.t.reshape(3, 1) * 100,
    )
    back = read_camera(path, "cam1", 640, 480, units="cm")
    np.testing.assert_allclose(back.R, cam.R, atol=1e-12)
    np.testing.assert_allclose(back.t, cam.t)
    np.testing.assert_allclose(back.dist, [*cam.dist[:4], 0.0])


def test_the_utrecht_calibration_projects_the_board_to_the_floor():
    """Real checkerboard extrinsics in millimetres: the board's origin and its far corner
    lie in front of the camera, inside its image."""
    root = shared_path("utrecht_4cam")
    cam = read_camera(root / "cam1" / "config.xml", "cam1", 644, 486, units="mm")
    board = np.array([[0.0, 0.0, 0.0], [7 * 0.115, 5 * 0.115, 0.0]])
    pixels, depth = cam.project(board)
    assert np.all(depth > 1.0) and np.all(depth < 10.0)
    assert np.all((pixels >= 0) & (pixels < [644, 486]))
    assert np.linalg.norm(cam.centre) < 10.0


def test_missing_fields_and_bad_files_are_named(tmp_path: Path):
    cam = camera()
    with pytest.raises(InputError, match=r"nope\.yml: calibration file not found"):
        read_camera(tmp_path / "nope.yml", "cam1", 640, 480)
    bad = tmp_path / "bad.xml"
    bad.write_text("<?xml version='1.0'?><opencv_storage><camera_matrix>")
    with pytest.raises(InputError, match=r"bad\.xml: not a readable OpenCV FileStorage file"):
        read_camera(bad, "cam1", 640, 480)
    path = write_fields(tmp_path / "no_t.yml", camera_matrix=cam.K, rvec=np.zeros((3, 1)))
    with pytest.raises(InputError, match=r"no_t\.yml: no translation field \(looked for"):
        read_camera(path, "cam1", 640, 480)
    path = write_fields(
        tmp_path / "rot.yml", camera_matrix=cam.K, rvec=np.zeros((4, 1)), tvec=np.zeros((3, 1))
    )
    with pytest.raises(InputError, match=r"rot\.yml: rvec must be a rotation vector \(3 values\)"):
        read_camera(path, "cam1", 640, 480)
    path = write_fields(
        tmp_path / "thin.yml",
        camera_matrix=cam.K,
        dist=np.array([[0.1, 0, 0, 0, 0, 0.2, 0, 0]]),
        rvec=np.zeros((3, 1)),
        tvec=np.ones((3, 1)),
    )
    with pytest.raises(InputError, match=r"thin\.yml: dist has 8 coefficients; only the radial"):
        read_camera(path, "cam1", 640, 480)
    write_camera(tmp_path / "size.yml", cam)
    with pytest.raises(InputError, match=r"size\.yml: calibrated for 640x480 images, the take is"):
        read_camera(tmp_path / "size.yml", "cam1", 320, 240)
    path = write_fields(
        tmp_path / "neg.yml",
        camera_matrix=-cam.K,
        rvec=np.zeros((3, 1)),
        tvec=np.ones((3, 1)),
    )
    with pytest.raises(InputError, match=r"neg\.yml: camera cam1: "):
        read_camera(path, "cam1", 640, 480)
    with pytest.raises(InputError, match="units must be one of m, cm, mm, got 'inch'"):
        read_camera(tmp_path / "size.yml", "cam1", 640, 480, units="inch")


def write_easymocap(folder: Path, cams: list[Camera], matrix: bool) -> tuple[Path, Path]:
    intri, extri = folder / "intri.yml", folder / "extri.yml"
    storage = cv2.FileStorage(str(intri), cv2.FILE_STORAGE_WRITE)
    storage.startWriteStruct("names", cv2.FileNode_SEQ)
    for cam in cams:
        storage.write("", cam.name)
    storage.endWriteStruct()
    for cam in cams:
        storage.write(f"K_{cam.name}", cam.K)
        storage.write(f"dist_{cam.name}", cam.dist.reshape(1, 5))
    storage.release()
    storage = cv2.FileStorage(str(extri), cv2.FILE_STORAGE_WRITE)
    for cam in cams:
        if matrix:
            storage.write(f"Rot_{cam.name}", cam.R)
        else:
            storage.write(f"R_{cam.name}", cv2.Rodrigues(cam.R)[0])
        storage.write(f"T_{cam.name}", cam.t.reshape(3, 1))
    storage.release()
    return intri, extri


@pytest.mark.parametrize("matrix", [False, True])
def test_easymocap_pairs_are_read_in_the_asked_order(tmp_path: Path, matrix: bool):
    cams = [camera(i, f"{i:02d}") for i in range(3)]
    intri, extri = write_easymocap(tmp_path, cams, matrix)
    back = read_easymocap(intri, extri, {"02": (640, 480), "00": (640, 480)})
    assert [c.name for c in back] == ["02", "00"]
    np.testing.assert_allclose(back[0].R, cams[2].R, atol=1e-12)
    np.testing.assert_allclose(back[1].t, cams[0].t)
    with pytest.raises(InputError, match=r"intri\.yml: camera 07 is not in names \(00, 01, 02\)"):
        read_easymocap(intri, extri, {"07": (640, 480)})
