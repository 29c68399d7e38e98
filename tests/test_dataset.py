"""Dataset readers and writers, `perfcap check`, and every bad-input message."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from perfcap.cameras import Camera
from perfcap.check import check_dataset
from perfcap.cli import main
from perfcap.dataset import (
    NativeDataset,
    open_dataset,
    read_silhouette,
    threshold_image,
    write_cameras,
    write_dataset_json,
    write_groundtruth_joints,
    write_model,
    write_silhouette,
)
from perfcap.errors import InputError
from perfcap.skeleton import JOINT_NAMES, N_JOINTS

W, H = 64, 48
N_VERTICES = 42  # of the tiny dataset's model, an icosphere


def tiny_cameras() -> list[Camera]:
    K = [[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]]
    cams = []
    for i, angle in enumerate((0.0, np.pi / 2)):
        c, s = np.cos(angle), np.sin(angle)
        # Looking at the origin from 3 m along +x rotated about z, +z up (v down).
        centre = 3.0 * np.array([c, s, 0.0])
        z = -centre / 3.0
        x = np.array([-s, c, 0.0])
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        cams.append(Camera(f"cam{i}", W, H, K, R, -R @ centre))
    return cams


def disc(cx: float, cy: float, r: float) -> np.ndarray:
    v, u = np.mgrid[0:H, 0:W]
    return (u - cx) ** 2 + (v - cy) ** 2 <= r * r


@pytest.fixture
def native(tmp_path: Path) -> Path:
    """A 2-view, 3-frame native dataset with model and ground truth."""
    root = tmp_path / "ds"
    cams = tiny_cameras()
    write_dataset_json(root, "tiny", (0, 2), 25.0)
    write_cameras(root / "cameras.json", cams)
    for cam in cams:
        for f in range(3):
            write_silhouette(root / "silhouettes" / cam.name / f"{f:06d}.png", disc(32, 24, 8))
    rng = np.random.default_rng(0)
    # A closed, outward model at the origin with its joints inside: a valid one.
    ball = trimesh.creation.icosphere(subdivisions=1, radius=0.15)
    weights = rng.uniform(size=(N_VERTICES, N_JOINTS))
    weights /= weights.sum(axis=1, keepdims=True)
    joints = rng.uniform(-0.05, 0.05, size=(N_JOINTS, 3))
    write_model(root / "model", ball.vertices, ball.faces, joints, weights)
    write_groundtruth_joints(root, np.arange(3), np.zeros((3, N_JOINTS, 3)))
    return root


def test_native_round_trip(native: Path):
    ds = open_dataset(native)
    assert ds.name == "tiny" and ds.frames == [0, 1, 2] and ds.fps == 25.0
    cams = tiny_cameras()
    for a, b in zip(ds.cameras, cams, strict=True):
        np.testing.assert_allclose(a.K, b.K)
        np.testing.assert_allclose(a.R, b.R, atol=1e-12)
    np.testing.assert_array_equal(ds.silhouette("cam1", 2), disc(32, 24, 8))
    model = ds.model()
    assert model.vertices.shape == (N_VERTICES, 3)
    assert model.weights.shape == (N_VERTICES, N_JOINTS)
    frames, joints = ds.groundtruth_joints()
    assert joints.shape == (3, N_JOINTS, 3)
    assert check_dataset(ds).ok


def test_skeleton_in_any_order_is_reordered(native: Path):
    ds = open_dataset(native)
    model = ds.model()
    skel = json.loads((native / "model" / "skeleton.json").read_text())
    perm = np.random.default_rng(1).permutation(N_JOINTS)
    skel["joints"] = [skel["joints"][i] for i in perm]
    (native / "model" / "skeleton.json").write_text(json.dumps(skel))
    np.savez(native / "model" / "skinning.npz", weights=model.weights[:, perm])
    again = ds.model()
    np.testing.assert_allclose(again.joints, model.joints)
    np.testing.assert_allclose(again.weights, model.weights)
    np.testing.assert_array_equal(again.labels, model.labels)


def test_an_integer_mask_is_cut_at_half_its_range_as_in_floats():
    """Every value of 0/1, 8-bit and 16-bit masks (and 8-bit values in 16 bits): the
    integer comparison gives the float formula's mask."""
    for values in (
        np.array([0, 1], np.uint8),
        np.arange(256, dtype=np.uint8),
        np.arange(256, dtype=np.uint16),
        np.arange(65536, dtype=np.uint16),
    ):
        image = values.reshape(1, -1)
        full = 1.0 if values.max() == 1 else 255.0 if values.max() == 255 else 65535.0
        expected = (image.astype(np.float32) / np.float32(full)) > 0.5
        np.testing.assert_array_equal(threshold_image(image), expected)
        assert threshold_image(image).sum() == np.count_nonzero(values > full / 2)


@pytest.mark.parametrize("image_kind", ["gray8", "gray16", "bgr", "bgra", "float"])
def test_silhouettes_of_any_depth(tmp_path: Path, image_kind: str):
    mask = disc(20, 20, 10)
    if image_kind == "gray8":
        img = np.where(mask, 200, 30).astype(np.uint8)
    elif image_kind == "gray16":
        img = np.where(mask, 40000, 20000).astype(np.uint16)
    elif image_kind == "bgr":
        img = np.repeat(np.where(mask, 180, 60).astype(np.uint8)[..., None], 3, axis=2)
    elif image_kind == "bgra":
        img = np.full((H, W, 4), 255, np.uint8)
        img[..., 3] = np.where(mask, 255, 0)
    else:
        img = np.where(mask, 0.9, 0.1).astype(np.float32)
        np.testing.assert_array_equal(threshold_image(img), mask)
        return
    path = tmp_path / "s.png"
    cv2.imwrite(str(path), img)
    np.testing.assert_array_equal(read_silhouette(path), mask)


@pytest.mark.parametrize(
    ("kind", "on", "off"),
    [
        ("0/1 8-bit", 1, 0),
        ("0/1 16-bit", 1, 0),
        ("8-bit values in 16 bits", 255, 0),
        ("0/65535", 65535, 0),
    ],
)
def test_masks_as_people_save_them(tmp_path: Path, kind: str, on: int, off: int):
    mask = disc(30, 20, 12)
    dtype = np.uint8 if "8-bit" in kind and "16" not in kind else np.uint16
    path = tmp_path / "s.png"
    cv2.imwrite(str(path), np.where(mask, on, off).astype(dtype))
    assert cv2.imread(str(path), cv2.IMREAD_UNCHANGED).dtype == dtype
    np.testing.assert_array_equal(read_silhouette(path), mask)


def test_an_alpha_mask_with_0_1_alpha(tmp_path: Path):
    mask = disc(30, 20, 12)
    img = np.full((H, W, 4), 255, np.uint8)
    img[..., 3] = mask
    path = tmp_path / "s.png"
    cv2.imwrite(str(path), img)
    np.testing.assert_array_equal(read_silhouette(path), mask)


def test_a_jpeg_mask_keeps_its_shape_through_compression_noise(tmp_path: Path):
    mask = disc(30, 20, 12) | disc(12, 30, 6)
    path = tmp_path / "s.jpg"
    cv2.imwrite(str(path), np.where(mask, 255, 0).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 60])
    noisy = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert len(np.unique(noisy)) > 2  # the file really is noisy
    read = read_silhouette(path)
    # Only pixels on the contour may flip.
    edge = mask ^ cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert not np.any((read != mask) & ~edge)


def test_an_empty_mask_is_not_inverted(tmp_path: Path):
    path = tmp_path / "s.png"
    cv2.imwrite(str(path), np.zeros((H, W), np.uint8))
    assert not read_silhouette(path).any()


def test_an_inverted_mask_is_named(tmp_path: Path):
    path = tmp_path / "s.png"
    person = disc(30, 20, 12)
    cv2.imwrite(str(path), np.where(person, 0, 255).astype(np.uint8))
    with pytest.raises(InputError) as info:
        read_silhouette(path)
    covered = 100 * (1 - person.mean())
    assert str(info.value).startswith(f"{path}: foreground covers {covered:.0f}% of the image")
    assert "and 100% of its border" in str(info.value)
    assert "inverted" in str(info.value)


def errors_of(root: Path) -> list[str]:
    return check_dataset(NativeDataset(root)).errors


def test_missing_silhouette(native: Path):
    path = native / "silhouettes" / "cam0" / "000001.png"
    path.unlink()
    assert errors_of(native) == [f"camera cam0, frame 1: {path}: silhouette file not found"]


def test_corrupt_silhouette(native: Path):
    path = native / "silhouettes" / "cam1" / "000002.png"
    path.write_bytes(b"\x89PNG not really")
    assert errors_of(native) == [f"camera cam1, frame 2: {path}: unreadable image"]


def test_wrong_size_silhouette(native: Path):
    path = native / "silhouettes" / "cam1" / "000000.png"
    cv2.imwrite(str(path), np.zeros((10, 20), np.uint8))
    assert errors_of(native) == [f"camera cam1, frame 0: {path}: image is 20x10, expected {W}x{H}"]


def test_empty_silhouette(native: Path):
    path = native / "silhouettes" / "cam0" / "000002.png"
    write_silhouette(path, np.zeros((H, W), bool))
    assert errors_of(native) == [f"camera cam0, frame 2: {path}: empty silhouette"]


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda c: c["cameras"][1].update(R=np.diag([1, -1, 1]).tolist()), "camera cam1: R is not"),
        (
            lambda c: c["cameras"][0].update(K=[[0, 0, 1], [0, 1, 1], [0, 0, 1]]),
            "camera cam0: focal",
        ),
        (lambda c: c["cameras"][0].pop("t"), "camera cam0: missing key 't'"),
        (lambda c: c["cameras"][0].update(t=[0, 1]), "camera cam0: t must have shape (3,)"),
        (lambda c: c.update(cameras=[]), "'cameras' must be a non-empty list"),
    ],
)
def test_bad_calibration(native: Path, edit, message):
    path = native / "cameras.json"
    cams = json.loads(path.read_text())
    edit(cams)
    path.write_text(json.dumps(cams))
    with pytest.raises(InputError) as err:
        NativeDataset(native)
    assert str(err.value).startswith(f"{path}: ")
    assert message in str(err.value)


def test_non_finite_calibration_from_json(native: Path):
    path = native / "cameras.json"
    path.write_text(path.read_text().replace("60.0", "NaN", 1))
    with pytest.raises(InputError, match=r"camera cam0: K has non-finite values"):
        NativeDataset(native)


def test_bad_dataset_json(native: Path):
    path = native / "dataset.json"
    path.write_text("{broken")
    with pytest.raises(InputError, match=rf"^{path}: not valid JSON"):
        NativeDataset(native)
    path.write_text(json.dumps({"name": "x", "format_version": 1}))
    with pytest.raises(InputError, match=rf"^{path}: missing key 'frames'"):
        NativeDataset(native)
    path.write_text(json.dumps({"name": "x", "format_version": 1, "frames": [3, 1]}))
    with pytest.raises(InputError, match=r"need 0 <= first <= last"):
        NativeDataset(native)
    (native / "dataset.json").unlink()
    with pytest.raises(InputError, match=rf"^{path}: file not found"):
        NativeDataset(native)


def test_bad_model_files(native: Path):
    skel = native / "model" / "skeleton.json"
    data = json.loads(skel.read_text())
    data["joints"] = data["joints"][:-1]
    skel.write_text(json.dumps(data))
    report = check_dataset(NativeDataset(native))
    assert report.errors == [f"{skel}: missing joint(s) {JOINT_NAMES[-1]}"]
    assert check_dataset(NativeDataset(native), frames=[]).errors == report.errors
    # A frame's check reads its silhouettes only: the model is the dataset check's.
    assert check_dataset(NativeDataset(native), frames=[1]).ok
    data = json.loads(skel.read_text())
    data["joints"].append({"name": JOINT_NAMES[-1], "parent": "pelvis", "position": [0, 0, 0]})
    skel.write_text(json.dumps(data))
    with pytest.raises(InputError, match="joint ankle_r has parent 'pelvis', expected 'knee_r'"):
        NativeDataset(native).model()
    data["joints"][-1]["parent"] = "knee_r"
    skel.write_text(json.dumps(data))
    np.savez(native / "model" / "skinning.npz", weights=np.ones((N_VERTICES, 3)))
    with pytest.raises(InputError, match=r"skinning.npz: weights must have shape \(42, 15\)"):
        NativeDataset(native).model()
    np.savez(native / "model" / "skinning.npz", labels=np.full(N_VERTICES, 2))
    with pytest.raises(InputError, match="labels must name non-leaf joints only"):
        NativeDataset(native).model()
    (native / "model" / "mesh.ply").write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(InputError, match=r"mesh.ply: not a readable mesh"):
        NativeDataset(native).model()


def test_cli_check_native(native: Path, capsys):
    assert main(["check", str(native)]) == 0
    out = capsys.readouterr().out
    assert "cameras   2 at 64x48" in out and "status    ok" in out
    (native / "silhouettes" / "cam0" / "000001.png").unlink()
    assert main(["check", str(native)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"error: camera cam0, frame 1: {native}/silhouettes/cam0/000001.png: "
        "silhouette file not found"
    ]


def test_cli_user_error_is_one_line(tmp_path: Path, capsys):
    assert main(["check", str(tmp_path / "nowhere")]) == 2
    assert (
        capsys.readouterr().err
        == f"perfcap: error: {tmp_path / 'nowhere'}: dataset folder not found\n"
    )


# --- the vlasic layout, written from tiny cameras ----------------------------------


def vlasic(root: Path, scale: float = 1.0) -> Path:
    """A 2-view, 2-frame dataset in Vlasic et al.'s layout; ``scale`` resizes the images
    (not the calibration)."""
    (root / "calibration").mkdir(parents=True)
    (root / "silhouettes").mkdir()
    for number, cam in enumerate(tiny_cameras(), start=1):
        np.savetxt(root / "calibration" / f"Camera{number}.Pmat.cal", cam.projection_matrix)
        for frame in (0, 1):
            image = np.where(disc(30, 20, 10), 255, 0).astype(np.uint8)
            size = (round(W * scale), round(H * scale))
            image = cv2.resize(image, size, interpolation=cv2.INTER_NEAREST)
            cv2.imwrite(str(root / "silhouettes" / f"Silhouette{number}_{frame:04d}.png"), image)
    return root


def test_vlasic_up_axis_and_frame_rate_from_the_config(tmp_path: Path):
    root = vlasic(tmp_path / "v")
    default = open_dataset(root, format="vlasic")
    assert (default.up, default.fps) == ("+y", 30.0)
    ds = open_dataset(root, format="vlasic", up="+z", fps=50.0)
    assert (ds.up, ds.fps) == ("+z", 50.0)
    with pytest.raises(InputError, match=rf"^{root}: up must be one of .*, got 'z'$"):
        open_dataset(root, format="vlasic", up="z")
    with pytest.raises(InputError, match=rf"^{root}: fps must be a positive number, got 0.0$"):
        open_dataset(root, format="vlasic", fps=0.0)


def test_up_and_fps_of_a_native_dataset_are_its_own(native: Path):
    with pytest.raises(InputError, match=rf"^{native}: a native dataset's up axis and frame"):
        open_dataset(native, up="+y")


@pytest.mark.parametrize("scale", [0.5, 2.0])
def test_vlasic_images_resized_against_the_calibration_are_named(tmp_path: Path, scale: float):
    root = vlasic(tmp_path / "v", scale)
    size = f"{round(W * scale)}x{round(H * scale)}"
    with pytest.raises(InputError) as info:
        open_dataset(root, format="vlasic")
    message = str(info.value)
    assert message.startswith("camera Camera1: principal point (32, 24) px is far from")
    assert f"of its {size} silhouettes (Silhouette1_0000.png)" in message


def test_the_cli_reads_a_vlasic_datasets_up_axis(tmp_path: Path, capsys):
    root = vlasic(tmp_path / "v")
    assert main(["check", str(root), "--format", "vlasic", "--up", "+z", "--fps", "50"]) == 0
    out = capsys.readouterr().out
    assert "+z" in out and "50" in out


# --- the real Vlasic crane sequence -------------------------------------------------


def test_crane_summary(crane_dir: Path, capsys):
    assert main(["check", str(crane_dir), "--format", "vlasic"]) == 0
    out = capsys.readouterr().out
    assert "frames    0-19 (20 frames" in out
    assert "cameras   8 at 1600x1200" in out
    assert "status    ok" in out


def test_crane_cameras_agree_with_projection_matrices(crane_dir: Path):
    ds = open_dataset(crane_dir, format="vlasic")
    for cam in ds.cameras:
        number = int(cam.name.removeprefix("Camera"))
        P = np.loadtxt(crane_dir / "calibration" / f"Camera{number}.Pmat.cal")
        # The centre is P's right null vector.
        _, _, vt = np.linalg.svd(P)
        centre = vt[-1, :3] / vt[-1, 3]
        np.testing.assert_allclose(cam.centre, centre, atol=1e-6)
        X = np.random.default_rng(0).uniform(-1, 1, size=(20, 3)) + [0, 1, 0]
        h = np.column_stack([X, np.ones(20)]) @ P.T
        pix, _ = cam.project(X)
        np.testing.assert_allclose(pix, h[:, :2] / h[:, 2:], atol=1e-6)


def test_crane_silhouette_rays_meet(crane_dir: Path):
    ds = open_dataset(crane_dir, format="vlasic")
    for frame in (0, 19):
        origins, dirs = [], []
        for cam in ds.cameras:
            mask = ds.silhouette(cam.name, frame)
            v, u = np.nonzero(mask)
            o, d = cam.rays(np.array([[u.mean(), v.mean()]]))
            origins.append(o)
            dirs.append(d[0])
        origins, dirs = np.array(origins), np.array(dirs)
        # Least-squares point closest to all rays.
        proj = np.eye(3) - dirs[:, :, None] * dirs[:, None, :]
        point = np.linalg.solve(proj.sum(0), np.einsum("nij,nj->i", proj, origins))
        offsets = point - origins
        dist = np.linalg.norm(offsets - (offsets * dirs).sum(1, keepdims=True) * dirs, axis=1)
        assert dist.max() < 0.3, dist
        assert 0.0 < point[1] < 2.0  # +Y up: the subject's centre is above the floor


def test_crane_bad_calibration_file(crane_dir: Path, tmp_path: Path):
    root = tmp_path / "crane"
    (root / "calibration").mkdir(parents=True)
    (root / "silhouettes").symlink_to(crane_dir / "silhouettes")
    for f in (crane_dir / "calibration").iterdir():
        (root / "calibration" / f.name).write_text(f.read_text())
    bad = root / "calibration" / "Camera3.Pmat.cal"
    bad.write_text("1 2 3\n4 5 6\n")
    with pytest.raises(InputError, match=rf"^{bad}: expected 12 numbers for a 3x4 matrix, got 6$"):
        open_dataset(root, format="vlasic")
    bad.write_text("1 2 x 4\n" * 3)
    with pytest.raises(InputError, match=rf"^{bad}: calibration file has non-numeric entries$"):
        open_dataset(root, format="vlasic")


# --- a supplied reference model is validated ---------------------------------------


@pytest.fixture(scope="module")
def kicking(tmp_path_factory) -> Path:
    """4 views of a first frame with a knee lifted (not left-right symmetric), with its
    true model."""
    from perfcap.config import section_defaults
    from perfcap.synth import write_synthetic_dataset

    root = tmp_path_factory.mktemp("model") / "kick"
    p = section_defaults("synth")
    p.update(frames=1, cameras=4, width=320, height=240, motion="kick", start=25)
    write_synthetic_dataset(root, p, name="kick")
    return root


def with_model(kicking: Path, tmp_path: Path, change) -> Path:
    """A copy of the kick dataset (silhouettes linked) whose model ``change`` edits."""
    import shutil

    from perfcap.dataset import read_model, write_model

    root = tmp_path / "ds"
    shutil.copytree(kicking, root, ignore=shutil.ignore_patterns("silhouettes"))
    (root / "silhouettes").symlink_to(kicking / "silhouettes")
    model = read_model(kicking / "model")
    vertices, faces, joints = change(model.vertices.copy(), model.faces.copy(), model.joints.copy())
    write_model(root / "model", vertices, faces, joints, model.weights)
    return root


def model_errors(root: Path) -> list[str]:
    return check_dataset(NativeDataset(root)).errors


def test_the_true_model_passes(kicking: Path):
    assert model_errors(kicking) == []


def test_an_open_mesh_is_named(kicking: Path, tmp_path: Path):
    root = with_model(kicking, tmp_path, lambda v, f, j: (v, f[10:], j))
    (error,) = model_errors(root)
    # Ten faces gone leave 3 x 10 boundary edges less those the faces shared.
    assert 12 <= int(re.search(r"\((\d+) boundary", error).group(1)) <= 30, error
    assert re.fullmatch(
        rf"{root / 'model' / 'mesh.ply'}: the mesh is not closed \(\d+ boundary edges\)", error
    )


def test_a_non_manifold_mesh_is_named(kicking: Path, tmp_path: Path):
    # A face added twice, both ways: its three edges are in four faces, none open.
    root = with_model(kicking, tmp_path, lambda v, f, j: (v, np.vstack([f, f[:1], f[:1, ::-1]]), j))
    assert model_errors(root) == [
        f"{root / 'model' / 'mesh.ply'}: the mesh is not manifold (3 edges in more than two faces)"
    ]


def test_a_mesh_with_a_flipped_face_is_named(kicking: Path, tmp_path: Path):
    def flip(v, f, j):
        f[100] = f[100, ::-1]
        return v, f, j

    root = with_model(kicking, tmp_path, flip)
    assert model_errors(root) == [
        f"{root / 'model' / 'mesh.ply'}: the faces are not consistently oriented"
    ]


def test_an_inward_mesh_is_named(kicking: Path, tmp_path: Path):
    root = with_model(kicking, tmp_path, lambda v, f, j: (v, f[:, ::-1], j))
    (error,) = model_errors(root)
    assert error.startswith(
        f"{root / 'model' / 'mesh.ply'}: the faces point inward (signed volume -"
    )


def test_a_joint_outside_the_mesh_is_named(kicking: Path, tmp_path: Path):
    def move(v, f, j):
        j[JOINT_NAMES.index("wrist_l")] += [0.0, 0.0, 0.3]
        return v, f, j

    root = with_model(kicking, tmp_path, move)
    (error,) = model_errors(root)
    assert re.fullmatch(
        rf"{root / 'model' / 'mesh.ply'}: joints outside the mesh: wrist_l \d+\.\d cm", error
    )


def test_a_misplaced_model_says_by_how_much(kicking: Path, tmp_path: Path):
    shift = np.array([0.3, 0.0, 0.0])
    root = with_model(kicking, tmp_path, lambda v, f, j: (v + shift, f, j + shift))
    (error,) = model_errors(root)
    match = re.fullmatch(
        rf"{root / 'model' / 'mesh.ply'}: (\d+)% of the model's vertices project outside the "
        r"frame-0 silhouettes; its projection is (\d+) cm off the silhouette in cam\d+",
        error,
    )
    assert match, error
    assert 20 <= int(match.group(2)) <= 40  # the 30 cm shift, seen across some view


def test_a_mirrored_model_is_named(kicking: Path, tmp_path: Path):
    def mirror(v, f, j):
        across = j[JOINT_NAMES.index("shoulder_l")] - j[JOINT_NAMES.index("shoulder_r")]
        n = across / np.linalg.norm(across)
        c = v.mean(axis=0)
        # Reflected geometry, faces re-wound to stay outward, joint names kept.
        return v - 2 * ((v - c) @ n)[:, None] * n, f[:, ::-1], j - 2 * ((j - c) @ n)[:, None] * n

    root = with_model(kicking, tmp_path, mirror)
    (error,) = model_errors(root)
    assert "project outside the frame-0 silhouettes" in error
    assert error.endswith("mirrored left-right?")


def test_weight_rows_not_summing_to_one_are_named(kicking: Path, tmp_path: Path):
    from perfcap.dataset import read_model
    from perfcap.io import save_npz

    root = with_model(kicking, tmp_path, lambda v, f, j: (v, f, j))
    weights = read_model(root / "model").weights.copy()
    weights[7] *= 0.5
    save_npz(root / "model" / "skinning.npz", {"weights": weights})
    (error,) = model_errors(root)
    assert error == (
        f"{root / 'model' / 'skinning.npz'}: weight rows must sum to 1 "
        "(1 do not; row 7 sums to 0.5)"
    )


def test_a_bad_missing_view_policy_is_named(native: Path):
    from perfcap.stages import open_spec

    with pytest.raises(InputError, match=r"^missing_views must be one of error, skip, got 'x'$"):
        open_spec({"path": str(native), "missing_views": "x"})
    meta = json.loads((native / "dataset.json").read_text())
    (native / "dataset.json").write_text(json.dumps({**meta, "missing_views": "x"}))
    with pytest.raises(
        InputError, match=rf"^{native / 'dataset.json'}: missing_views must be one of error, skip"
    ):
        open_dataset(native)


def test_image_size_reads_a_png_header_and_decodes_other_formats(tmp_path):
    from perfcap.dataset import _image_size

    for name, image in (
        ("mask.png", np.zeros((37, 53), np.uint8)),
        ("deep.png", np.zeros((41, 29, 3), np.uint16)),
        ("mask.jpg", np.zeros((37, 53), np.uint8)),
        ("mask.bmp", np.zeros((12, 7), np.uint8)),
    ):
        cv2.imwrite(str(tmp_path / name), image)
        assert _image_size(tmp_path / name) == (image.shape[1], image.shape[0])
    (tmp_path / "cut.png").write_bytes((tmp_path / "mask.png").read_bytes()[:20])
    with pytest.raises(InputError, match=r"cut\.png: unreadable image"):
        _image_size(tmp_path / "cut.png")
