"""Synthetic sequences: rigs, the dataset writer, determinism and noise."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from perfcap.config import section_defaults
from perfcap.dataset import open_dataset
from perfcap.errors import InputError
from perfcap.synth import look_at, make_rig, write_synthetic_dataset


def params(**changes) -> dict:
    p = section_defaults("synth")
    p.update(frames=5, cameras=8, width=640, height=480)
    for key, value in changes.items():
        if isinstance(value, dict):
            p[key] = {**p[key], **value}
        else:
            p[key] = value
    return p


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "clean"
    write_synthetic_dataset(out, params(), name="clean")
    return out


def test_look_at_axes():
    R, t = look_at(np.array([0.0, -3.0, 1.0]), np.array([0.0, 0.0, 1.0]), np.array([0, 0, 1.0]))
    np.testing.assert_allclose(R, [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(-R.T @ t, [0.0, -3.0, 1.0])


def test_rig_frames_the_subject():
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.5, -0.3, 0.0], [0.5, 0.3, 1.8], size=(2000, 3))
    for rig, n in (("ring", 8), ("ring", 3), ("humaneva", 4)):
        cams = make_rig(rig, n, 3.5, [1.0, 2.2], 320, 240, pts)
        assert len(cams) == n
        for cam in cams:
            pix, depth = cam.project(pts)
            assert np.all(depth > 0)
            assert pix.min() >= 0 and pix[:, 0].max() <= 319 and pix[:, 1].max() <= 239
        # The focal length is the largest that fits: some point is near an image edge.
        margins = []
        for cam in cams:
            pix, _ = cam.project(pts)
            margins.append(min(pix.min(), 319 - pix[:, 0].max(), 239 - pix[:, 1].max()))
        assert min(margins) < 0.1 * 240


def test_dataset_is_complete_and_consistent(clean: Path):
    ds = open_dataset(clean)
    assert ds.frames == [0, 1, 2, 3, 4] and len(ds.cameras) == 8
    frames, joints = ds.groundtruth_joints()
    model = ds.model()
    # The reference model is the tracking-resolution body posed at frame 0.
    np.testing.assert_allclose(model.joints, joints[0], atol=1e-6)
    assert 4000 <= len(model.vertices) <= 6000
    parts = np.load(clean / "groundtruth" / "mesh_parts.npy")
    assert set(np.unique(parts)) == {0, 1, 3, 4, 6, 7, 9, 10, 12, 13}
    for f in ds.frames:
        assert ds.groundtruth_mesh_path(f) is not None
    meta = json.loads((clean / "dataset.json").read_text())
    assert meta["synthetic"]["params"]["motion"] == "jumping_jacks"


def test_silhouettes_contain_the_joints(clean: Path):
    ds = open_dataset(clean)
    _, joints = ds.groundtruth_joints()
    for f in ds.frames:
        for cam in ds.cameras:
            mask = ds.silhouette(cam.name, f)
            pix, _ = cam.project(joints[f])
            u, v = np.round(pix).astype(int).T
            inside = mask[v, u]
            # The crown joint (head) sits a few mm above the scalp: allow one pixel.
            assert inside[np.arange(15) != 2].all(), (f, cam.name)
            near = mask[max(v[2] - 1, 0) : v[2] + 2, max(u[2] - 1, 0) : u[2] + 2]
            assert near.any()


def test_deterministic(clean: Path, tmp_path: Path):
    again = tmp_path / "again"
    write_synthetic_dataset(again, params(), name="clean")
    for path in sorted(clean.rglob("*")):
        if path.is_file():
            assert path.read_bytes() == (again / path.relative_to(clean)).read_bytes(), path


def test_noise_dropped_view_and_calibration_error(clean: Path, tmp_path: Path):
    out = tmp_path / "noisy"
    noise = {"blobs": 2, "holes": 2, "dropped_views": [3], "occluder_views": [1]}
    noise["occluder_fraction"] = 0.2
    p = params(noise=noise, calibration_noise={"pixels": 2.0, "degrees": 0.5})
    write_synthetic_dataset(out, p, name="noisy")
    assert not (out / "silhouettes" / "cam03").exists()
    ds, ref = open_dataset(out), open_dataset(clean)
    for i in (0, 2):
        a, b = ds.silhouette(i, 2), ref.silhouette(i, 2)
        assert (a != b).any()
    # Cameras are written with errors; the truth is kept in dataset.json.
    meta = json.loads((out / "dataset.json").read_text())
    true_K = np.array(meta["synthetic"]["cameras_true"][0]["K"])
    assert 0.1 < np.abs(ds.cameras[0].K - true_K).max() < 10
    np.testing.assert_allclose(ds.cameras[0].centre, ref.cameras[0].centre, atol=1e-9)


def test_bad_motion_name(tmp_path: Path):
    with pytest.raises(InputError, match="moonwalk"):
        write_synthetic_dataset(tmp_path / "x", params(motion="moonwalk"))
    assert not (tmp_path / "x" / "dataset.json").exists()


def test_bad_parameter_fails_before_rendering(tmp_path: Path):
    """A path object where the schema wants a string fails at once, naming the key."""
    with pytest.raises(InputError, match=r"^synth\.bvh: PosixPath\('clip\.bvh'\) is not of type"):
        write_synthetic_dataset(tmp_path / "y", params(bvh=Path("clip.bvh")))
    assert not (tmp_path / "y").exists()
    with pytest.raises(InputError, match=r"^synth\.frames: 0 is less than the minimum of 1$"):
        write_synthetic_dataset(tmp_path / "y", params(frames=0))


def test_cli_synth_then_check(tmp_path: Path, capsys):
    from perfcap.cli import main

    out = tmp_path / "cli"
    args = ["synth", "--out", str(out), "--frames", "2", "--cameras", "4", "--motion", "squat"]
    args += ["--width", "320", "--height", "240", "--set", "noise.dropped_views=[1]"]
    assert main(args) == 0
    # Dropped views are missing on purpose: the dataset says to skip them...
    assert main(["check", str(out)]) == 0
    out_text = capsys.readouterr().out
    assert "missing   2 silhouette(s) missing or unreadable, skipped as missing views" in out_text
    assert "(cam01)" in out_text
    # ... and the policy of the command line wins.
    assert main(["check", str(out), "--missing-views", "error"]) == 2
    err = capsys.readouterr().err
    assert "camera cam01, frame 0:" in err and "silhouette file not found" in err
    assert main(["synth", "--out", str(out), "--set", "noise.blobs=-1"]) == 2
    assert capsys.readouterr().err.strip() == (
        "perfcap: error: synth.noise.blobs: -1 is less than the minimum of 0"
    )


def test_cmu_clip_through_synth(tmp_path: Path):
    from conftest import shared_path

    bvh = shared_path("cmu", "01_01.bvh")
    out = tmp_path / "cmu"
    p = params(motion="bvh", bvh=str(bvh), bvh_start=600, frames=4, cameras=4, fps=30.0)
    write_synthetic_dataset(out, p, name="cmu")
    ds = open_dataset(out)
    _, joints = ds.groundtruth_joints()
    assert joints.shape == (4, 15, 3)
    # Feet near the floor while walking, head well above it.
    assert joints[:, [11, 14], 2].min() > 0.0 and joints[:, [11, 14], 2].min() < 0.15
    assert joints[:, 2, 2].min() > 1.4
    with pytest.raises(InputError, match="bvh_start 99999 is past the clip"):
        write_synthetic_dataset(tmp_path / "x", params(motion="bvh", bvh=str(bvh), bvh_start=99999))


def test_a_bvh_clip_plays_at_synth_speed():
    from conftest import shared_path

    from perfcap.body import forward_kinematics, load_body
    from perfcap.synth import make_motion_for

    bvh = str(shared_path("cmu", "01_01.bvh"))
    rest = load_body("average").joints
    base = params(motion="bvh", bvh=bvh, bvh_start=600, fps=30.0)

    def pelvis_relative(speed: float, frames: int) -> np.ndarray:
        motion = make_motion_for({**base, "speed": speed, "frames": frames}, rest)
        assert motion.fps == 30.0 and motion.n_frames == frames
        joints = forward_kinematics(rest, motion.local_rotations, motion.root_translation)[0]
        return joints - joints[:, :1]

    # At 3x, frame i is the recording's time 3 i / 30 s: frame 3 i of the 1x clip (the
    # root is re-centred over each window, so the pose is compared about the pelvis).
    fast, slow = pelvis_relative(3.0, 6), pelvis_relative(1.0, 16)
    np.testing.assert_allclose(fast, slow[::3], atol=1e-6)
    assert np.abs(fast[1:] - fast[:-1]).max() > 2 * np.abs(slow[1:6] - slow[:5]).max()
    with pytest.raises(InputError, match=r"^config: synth\.speed: must be positive, got -1$"):
        make_motion_for({**base, "speed": -1.0, "frames": 4}, rest)


def test_a_dressed_shaped_subject_in_a_y_up_world_without_model(tmp_path: Path):
    from perfcap.io import read_mesh
    from perfcap.render import overlap_error, render_silhouette
    from perfcap.shape import Shape, shaped_body, standing_height

    shape = {"gender": 0.1, "stature": 1.58, "thigh": 1.1}
    out = tmp_path / "dressed"
    p = params(frames=2, width=320, height=240, clothing=["skirt"], up="+y")
    p.update(shape=shape, model=False)
    write_synthetic_dataset(out, p, name="dressed")
    ds = open_dataset(out)
    assert ds.up == "+y" and not ds.has_model()
    v, f, _ = read_mesh(out / "groundtruth" / "meshes" / "000000.ply")
    body = shaped_body(Shape(**shape), "full")
    assert len(v) == len(body.vertices) + 720  # the skirt is part of the surface
    # +Y is up: the subject's height lies along y, its ankles at their rest height.
    assert np.ptp(v[:, 1]) == pytest.approx(standing_height(body), abs=0.1)
    ankles = ds.groundtruth_joints()[1][0][[11, 14]]
    np.testing.assert_allclose(ankles[:, 1], body.joints[11, 2], atol=0.01)
    parts = np.load(out / "groundtruth" / "mesh_parts.npy")
    assert len(parts) == len(v)
    # The written cameras see the written ground truth where the silhouettes are.
    for cam in ds.cameras:
        assert overlap_error(render_silhouette(cam, v, f), ds.silhouette(cam.name, 0)) < 0.5


def test_start_heading_and_smoothed_weights(tmp_path: Path):
    from perfcap.synth import make_sequence

    base = make_sequence(params(frames=300, motion="kick"))
    later = make_sequence(params(frames=4, motion="kick", start=8))
    np.testing.assert_allclose(later.joints, base.joints[8:12], atol=1e-9)
    turned = make_sequence(params(frames=1, heading=90.0))
    straight = make_sequence(params(frames=1))
    # 90 degrees about +Z: (x, y) -> (-y, x).
    np.testing.assert_allclose(turned.joints[0][:, 0], -straight.joints[0][:, 1], atol=1e-9)
    np.testing.assert_allclose(turned.joints[0][:, 1], straight.joints[0][:, 0], atol=1e-9)
    smooth = make_sequence(params(frames=1, weight_smoothing=4))
    np.testing.assert_allclose(smooth.body.weights.sum(axis=1), 1.0, atol=1e-9)
    moved = np.abs(smooth.body.weights - straight.body.weights).max(axis=1)
    # Blend zones widen; the middle of each part keeps its weights.
    assert 0.05 < np.mean(moved > 0.05) < 0.6


def test_a_sequences_state_poses_its_body_as_the_sequence_does():
    """``Sequence.state``: the articulated model, driven by it, gives the sequence's own
    joints and skin (a turned start, mid-clip) to rounding."""
    from perfcap.articulated import pose_articulated
    from perfcap.synth import make_sequence

    p = section_defaults("synth")
    p.update(frames=3, motion="kick", start=25, heading=40.0)
    seq = make_sequence(p)
    b = seq.body
    for frame in range(3):
        vertices, joints, _ = pose_articulated(b.vertices, b.weights, b.joints, seq.state(frame))
        np.testing.assert_allclose(joints, seq.joints[frame], atol=1e-9)
        np.testing.assert_allclose(vertices, seq.vertices(frame), atol=1e-9)
