"""The workflow on camera videos: silhouettes made, then every stage as on any dataset."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from test_workflow import snakemake, write_config

from perfcap.config import deep_merge, section_defaults
from perfcap.dataset import open_dataset
from perfcap.segment import hull_agreement
from perfcap.synth import write_synthetic_dataset
from perfcap.synth_video import write_video_dataset

REPO = Path(__file__).resolve().parents[1]
UTRECHT = REPO.parent / "shared" / "data" / "utrecht_4cam"


def test_a_filmed_synthetic_sequence_is_segmented_tracked_and_scored(tmp_path: Path):
    """The body filmed over a textured room (6 views, 480x360), its rigged model and
    ground truth beside the takes: the tracker runs on the segmented silhouettes."""
    params = {"frames": 4, "cameras": 6, "width": 480, "height": 360, "seed": 0}
    write_synthetic_dataset(tmp_path / "native", deep_merge(section_defaults("synth"), params))
    write_video_dataset(tmp_path / "native", tmp_path / "filmed", with_model=True)
    work = tmp_path / "work"
    entry = {"path": str(tmp_path / "filmed"), "format": "video"}
    write_config(work, {"datasets": {"filmed": entry}})
    run = snakemake(work)
    assert run.returncode == 0, run.stderr[-3000:]
    results = work / "results" / "filmed"
    assert sorted(p.name for p in (results / "silhouettes" / "cam00").iterdir()) == [
        f"{f:06d}.png" for f in range(4)
    ]
    record = json.loads((results / "silhouettes" / "000002.json").read_text())
    assert set(record["views"]) == {f"cam{i:02d}" for i in range(6)}
    assert (results / "plots" / "silhouettes_000002.png").stat().st_size > 10_000
    metrics = pd.read_csv(results / "eval" / "metrics.csv")
    tracked = metrics[metrics["frame"] > 0]
    assert set(tracked["status"]) <= {"ok", "retried"}
    # Measured from the segmented silhouettes: joint error 1.8-2.0 mm, surface 1.7-1.8 mm.
    assert tracked["joint_mm"].max() < 5.0 and tracked["surface_mm"].max() < 4.5
    dry = snakemake(work, "-n")
    assert "Nothing to be done" in dry.stdout + dry.stderr


@pytest.mark.skipif(not UTRECHT.is_dir(), reason=f"the Utrecht videos are not at {UTRECHT}")
def test_utrecht_videos_give_silhouettes_that_agree_and_hulls(tmp_path: Path):
    """Five frames of a real 4-camera recording (644x486, strong barrel distortion, a
    millimetre checkerboard calibration): its hull, projected back, covers each view's
    silhouette and lies inside it (measured: covers 97.7-99.5 %, inside 99.1-99.8 %)."""
    entry = {"path": str(UTRECHT), "format": "video", "units": "mm", "frames": [0, 4]}
    write_config(tmp_path, {"datasets": {"utrecht": {**entry, "until": "hull"}}})
    run = snakemake(tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    results = tmp_path / "results" / "utrecht"
    hulls = sorted(p.name for p in (results / "hull").iterdir())
    assert hulls == [f"{f:06d}.ply" for f in range(5)]
    video = {"units": "mm", "silhouettes": str(results / "silhouettes")}
    dataset = open_dataset(UTRECHT, "video", frames=(0, 4), video=video)
    for frame in dataset.frames:
        masks = [dataset.silhouette(c.name, frame) for c in dataset.cameras]
        coverage, inside = hull_agreement(dataset.cameras, masks)
        assert coverage.min() >= 0.95 and inside.min() >= 0.95, (frame, coverage, inside)
        record = json.loads((results / "silhouettes" / f"{frame:06d}.json").read_text())
        assert all(v["stray_blobs"] == 0 for v in record["views"].values())
    assert not (results / "fit").exists()  # until: hull


def test_a_broken_take_stops_the_dataset_in_its_check(tmp_path: Path):
    params = {"frames": 2, "cameras": 4, "width": 320, "height": 240, "seed": 5}
    write_synthetic_dataset(tmp_path / "native", deep_merge(section_defaults("synth"), params))
    write_video_dataset(tmp_path / "native", tmp_path / "filmed", plate_frames=3)
    plate = tmp_path / "filmed" / "cam01" / "background" / "000001.png"
    plate.write_bytes(b"not an image")
    work = tmp_path / "work"
    write_config(
        work, {"datasets": {"filmed": {"path": str(tmp_path / "filmed"), "format": "video"}}}
    )
    run = snakemake(work)
    assert run.returncode != 0
    log = (work / "results" / "filmed" / "logs" / "check" / "dataset.log").read_text()
    assert f"camera cam01: {plate}: unreadable image" in log
    assert not (work / "results" / "filmed" / "background.npz").exists()
    assert not (work / "results" / "filmed" / "silhouettes").exists()
