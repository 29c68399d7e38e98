"""The video layout: takes, plates and calibrations found and read, bad input named."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from perfcap.check import check_dataset
from perfcap.dataset import VideoDataset, open_dataset
from perfcap.errors import InputError
from perfcap.filestorage import write_camera
from perfcap.synth import write_synthetic_dataset
from perfcap.synth_video import write_video_dataset
from perfcap.video import FrameSource, VideoLayout, list_video_frames

FRAMES = 3


@pytest.fixture(scope="module")
def filmed(tmp_path_factory) -> tuple[Path, Path]:
    """A native synthetic dataset (4 views, 320x240) and the same filmed as video."""
    root = tmp_path_factory.mktemp("video")
    params = {"frames": FRAMES, "cameras": 4, "width": 320, "height": 240, "seed": 2}
    from perfcap.config import deep_merge, section_defaults

    write_synthetic_dataset(root / "native", deep_merge(section_defaults("synth"), params))
    write_video_dataset(root / "native", root / "video", plate_frames=4)
    return root / "native", root / "video"


def copy_of(filmed, tmp_path: Path) -> Path:
    shutil.copytree(filmed[1], tmp_path / "video")
    return tmp_path / "video"


def test_the_filmed_dataset_reads_as_its_source(filmed):
    native = open_dataset(filmed[0])
    video = open_dataset(filmed[1], "video")
    assert [c.name for c in video.cameras] == [c.name for c in native.cameras]
    for a, b in zip(video.cameras, native.cameras, strict=True):
        np.testing.assert_allclose(a.K, b.K)
        np.testing.assert_allclose(a.R, b.R, atol=1e-12)
        np.testing.assert_allclose(a.t, b.t, atol=1e-12)
        assert (a.width, a.height) == (b.width, b.height)
    assert video.frames == list(range(FRAMES)) and video.fps == 30.0 and video.up == "+z"
    image = video.image("cam01", 2)
    expected = cv2.imread(str(filmed[1] / "cam01" / "video" / "000002.png"))
    np.testing.assert_array_equal(image, expected)
    report = check_dataset(video)
    assert report.ok, report.errors  # not segmented yet: only the recording is checked


def write_avi(folder: Path, out: Path, fps: float = 25.0) -> None:
    frames = sorted(folder.glob("*.png"))
    first = cv2.imread(str(frames[0]))
    writer = cv2.VideoWriter(
        str(out), cv2.VideoWriter_fourcc(*"MJPG"), fps, (first.shape[1], first.shape[0])
    )
    for path in frames:
        writer.write(cv2.imread(str(path)))
    writer.release()


def test_video_files_offsets_and_frame_rate(filmed, tmp_path: Path):
    root = copy_of(filmed, tmp_path)
    for camera in ("cam00", "cam02"):
        write_avi(root / camera / "video", root / camera / "video.avi")
        shutil.rmtree(root / camera / "video")
    source = FrameSource(root / "cam00" / "video.avi")
    assert source.count == FRAMES and (source.width, source.height) == (320, 240)
    png = cv2.imread(str(filmed[1] / "cam00" / "video" / "000001.png")).astype(float)
    assert np.abs(source.read(1).astype(float) - png).mean() < 4.0  # MJPG's loss only
    layout = VideoLayout(frame_offsets={"cam02": 1})
    assert list_video_frames(root, layout) == list(range(FRAMES - 1))
    video = VideoDataset(root, layout)
    assert video.fps == 25.0  # the first camera's take is a video
    np.testing.assert_array_equal(
        video.image("cam02", 0), FrameSource(root / "cam02" / "video.avi").read(1)
    )
    with pytest.raises(
        InputError, match=r"frame_offsets: .*: no camera named 'cam9' \(cameras: cam00"
    ):
        VideoDataset(root, VideoLayout(frame_offsets={"cam9": 1}))
    far = VideoDataset(root, layout, frames=(0, FRAMES - 1))
    problems = check_dataset(far, frames=[]).errors
    assert problems == [
        f"camera cam02: {root / 'cam02' / 'video.avi'}: frame {FRAMES - 1} is past the take "
        f"(frames 0-{FRAMES - 2} after its offset of 1)"
    ]


def test_bad_recordings_are_named(filmed, tmp_path: Path):
    root = copy_of(filmed, tmp_path)
    (root / "cam01" / "calibration.yml").unlink()
    with pytest.raises(
        InputError, match=r"camera cam01: expected one calibration file .* found none"
    ):
        VideoDataset(root)
    shutil.copy(root / "cam00" / "calibration.yml", root / "cam01" / "calibration.yml")
    shutil.copy(root / "cam00" / "calibration.yml", root / "cam01" / "other.xml")
    with pytest.raises(InputError, match=r"found calibration.yml, other.xml; set the dataset's"):
        VideoDataset(root)
    (root / "cam01" / "other.xml").unlink()
    (root / "cam03" / "video.avi").write_bytes(b"not a video" * 100)
    shutil.rmtree(root / "cam03" / "video")
    with pytest.raises(InputError, match=r"cam03/video.avi: unreadable video"):
        VideoDataset(root)
    (root / "cam03" / "video.avi").unlink()
    with pytest.raises(InputError, match=r"camera cam03: take .*cam03/video\[.avi\|.mp4"):
        VideoDataset(root)  # its plate is there: a camera without its take
    shutil.copytree(filmed[1] / "cam03" / "video", root / "cam03" / "video")
    small = root / "cam02" / "background"
    for path in small.glob("*.png"):
        cv2.imwrite(str(path), cv2.resize(cv2.imread(str(path)), (160, 120)))
    shutil.rmtree(root / "cam01" / "background")
    problems = check_dataset(VideoDataset(root), frames=[]).errors
    assert problems == [
        f"camera cam01: background plate {root / 'cam01' / 'background'}[.avi|.mp4|...] not found",
        f"camera cam02: {small}: background plate is 160x120, the take is 320x240",
    ]
    with pytest.raises(InputError, match=r"no take matches 'takes/\{camera\}' \(no camera found\)"):
        VideoDataset(root, VideoLayout(take="takes/{camera}"))


def test_a_millimetre_calibration_read_as_metres_is_named(filmed, tmp_path: Path):
    root = copy_of(filmed, tmp_path)
    video = VideoDataset(root)
    for camera in video.cameras:
        write_camera(root / camera.name / "calibration.yml", camera, units="mm")
    with pytest.raises(InputError, match=r"cameras lie up to \d+ m .* millimetres \(units: mm\)"):
        VideoDataset(root)
    metres = VideoDataset(root, VideoLayout(units="mm"))
    np.testing.assert_allclose(metres.cameras[0].t, video.cameras[0].t)


def test_an_easymocap_folder_is_read_with_its_own_patterns(filmed, tmp_path: Path):
    """EasyMocap keeps videos/<camera>/ frames and intri.yml/extri.yml at the top."""
    from test_filestorage import write_easymocap

    root = tmp_path / "mocap"
    source = VideoDataset(filmed[1])
    cameras = list(reversed(source.cameras))  # names listed in another order
    for camera in cameras:
        shutil.copytree(filmed[1] / camera.name / "video", root / "videos" / camera.name)
        shutil.copytree(filmed[1] / camera.name / "background", root / "plates" / camera.name)
    write_easymocap(root, cameras, matrix=False)
    layout = VideoLayout(take="videos/{camera}", plate="plates/{camera}")
    video = VideoDataset(root, layout)
    assert [c.name for c in video.cameras] == [c.name for c in cameras]
    np.testing.assert_allclose(video.camera("cam02").R, source.camera("cam02").R, atol=1e-7)
    assert check_dataset(video, frames=[]).ok
    shutil.rmtree(root / "videos" / "cam01")
    with pytest.raises(
        InputError, match=r"camera cam01: take .*videos/cam01\[.avi\|.mp4\|...\] not"
    ):
        VideoDataset(root, layout)
