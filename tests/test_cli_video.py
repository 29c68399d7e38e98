"""The ``perfcap`` command on a video dataset: check, silhouettes, then a hull from them."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from perfcap.config import deep_merge, section_defaults
from perfcap.synth import write_synthetic_dataset
from perfcap.synth_video import write_video_dataset


@pytest.fixture(scope="module")
def filmed(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("cli_video")
    params = {"frames": 2, "cameras": 4, "width": 320, "height": 240, "seed": 4}
    write_synthetic_dataset(root / "native", deep_merge(section_defaults("synth"), params))
    write_video_dataset(root / "native", root / "video", plate_frames=4)
    return root / "video"


def perfcap(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "perfcap.cli", *args]
    return subprocess.run(command, capture_output=True, text=True, cwd=cwd, timeout=300)


def test_check_segment_and_carve_by_hand(filmed: Path, tmp_path: Path):
    run = perfcap("check", str(filmed), "--format", "video", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "(video)" in run.stdout and "cameras   4 at 320x240" in run.stdout
    run = perfcap("silhouettes", str(filmed), "--format", "video", "--frame", "1", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    results = tmp_path / "results" / "video"
    assert (results / "background.npz").is_file()
    assert (
        sorted(p.name for p in (results / "silhouettes").glob("*/000001.png")) == ["000001.png"] * 4
    )
    run = perfcap("hull", str(filmed), "--format", "video", "--frame", "1", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert (results / "hull" / "000001.ply").stat().st_size > 10_000
    run = perfcap("hull", str(filmed), "--format", "video", "--frame", "0", cwd=tmp_path)
    assert run.returncode == 2
    missing = Path("results/video/silhouettes/cam00/000000.png")
    assert run.stderr.strip().splitlines() == [
        f"perfcap: error: {missing}: silhouette file not found (the silhouettes stage makes "
        f"it: perfcap silhouettes {filmed} --format video --frame 0)"
    ]


def test_bad_video_input_is_one_line(filmed: Path, tmp_path: Path):
    root = tmp_path / "video"
    shutil.copytree(filmed, root)
    run = perfcap("silhouettes", str(root), "--frame", "0", cwd=tmp_path)
    assert run.returncode == 2
    assert run.stderr.strip().splitlines() == [
        f"perfcap: error: {root}: silhouettes are made for video datasets (--format video)"
    ]
    run = perfcap("check", str(root), "--format", "video", "--offset", "cam01=x", cwd=tmp_path)
    assert run.stderr.strip().splitlines() == [
        "perfcap: error: --offset 'cam01=x': expected CAMERA=N with N >= 0"
    ]
    (root / "cam02" / "calibration.yml").write_text("%YAML:1.0\n---\ncamera_matrix: [1, 2\n")
    run = perfcap("check", str(root), "--format", "video", cwd=tmp_path)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        f"perfcap: error: {root / 'cam02' / 'calibration.yml'}: not a readable OpenCV"
    ), lines
