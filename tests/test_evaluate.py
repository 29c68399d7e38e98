"""Evaluation metrics against independent computations."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from perfcap.evaluate import joint_error, partition_quality, surface_error
from perfcap.stages import report_frames, run_summary, stage_seconds


def test_joint_error_ignores_the_pelvis():
    truth = np.zeros((15, 3))
    fitted = truth.copy()
    fitted[0] = [1.0, 0, 0]  # the pelvis is not scored
    fitted[1:, 2] = 0.014
    assert joint_error(fitted, truth) == pytest.approx(0.014)


def test_surface_error_of_a_sphere():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    points = sphere.vertices * 1.02  # 2 cm outside
    mean, p95 = surface_error(points, sphere.vertices, sphere.faces)
    assert mean == pytest.approx(0.02, abs=1e-3) and p95 == pytest.approx(0.02, abs=2e-3)


def test_partition_quality_on_a_split_sphere():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    parts = np.where(sphere.vertices[:, 2] > 0, 3, 6)
    rng = np.random.default_rng(0)
    surface = sphere.vertices[rng.choice(len(sphere.vertices), 400)] * 1.001
    phantom = rng.normal(size=(100, 3))
    phantom = phantom / np.linalg.norm(phantom, axis=1, keepdims=True) * 0.6  # 10 cm out
    points = np.vstack([surface, phantom])
    part = np.concatenate([np.where(surface[:, 2] > 0, 3, 6), np.full(100, 3)])
    part[:40] = 9  # 40 of the 400 surface points mislabelled
    group = np.concatenate([np.zeros(400, int), np.full(100, 2)])
    group[[50, 51]] = 2  # two correctly labelled true-surface points dropped
    q = partition_quality(points, part, group, sphere.vertices, sphere.faces, parts)
    assert q["phantom_fraction"] == pytest.approx(0.2)
    assert q["phantom_recall"] == pytest.approx(1.0)
    assert q["true_dropped"] == pytest.approx(2 / 400)
    assert q["part_accuracy"] == pytest.approx(358 / 398, abs=0.01)


def test_summary_and_stage_seconds(tmp_path: Path):
    frames = []
    for f, (status, err) in enumerate([("reference", 0.0), ("ok", 12.0), ("diverged", 30.0)]):
        path = tmp_path / f"{f}.json"
        path.write_text(json.dumps({"frame": f, "status": status, "joint_mm": err}))
        frames.append(path)
    bench = tmp_path / "benchmarks" / "track"
    bench.mkdir(parents=True)
    for f, s in enumerate((1.0, 2.0, 4.0)):
        (bench / f"{f:06d}.tsv").write_text(f"s\th:m:s\tmax_rss\n{s}\t0:00:01\t100.5\n")
    model = tmp_path / "benchmarks" / "model.tsv"
    model.write_text("s\th:m:s\tmax_rss\n0.5\t0:00:00\t80\n")
    files = sorted(bench.glob("*.tsv")) + [model]
    seconds = stage_seconds(files)
    assert seconds["track"]["jobs"] == 3 and seconds["track"]["mean_s"] == pytest.approx(7 / 3)
    assert seconds["model"]["total_s"] == 0.5
    summary = run_summary(frames, files, tmp_path / "m.csv", tmp_path / "s.json")
    # The reference frame (zero error by construction) is apart, not in the means.
    assert summary["metrics"]["joint_mm"] == {"mean": 21.0, "median": 21.0, "max": 30.0}
    assert summary["reference"] == {"frame": 0, "joint_mm": 0.0}
    assert summary["status"] == {"reference": 1, "ok": 1, "diverged": 1}
    assert (tmp_path / "m.csv").read_text().splitlines()[0] == "frame,status,joint_mm"


def test_report_frames():
    assert report_frames(list(range(10))) == [1, 5, 9]
    assert report_frames([0, 1]) == [1]
    assert report_frames([7]) == [7]


def test_a_frame_seconds_come_from_its_track_jobs_timing_table(tmp_path: Path):
    from perfcap.errors import InputError
    from perfcap.stages import frame_seconds

    table = tmp_path / "track_000000-000002.tsv"
    table.write_text("frame\tstatus\tseconds\n0\treference\t0.3\n1\tok\t0.61\n2\tok\t0.58\n")
    assert frame_seconds(table, 1) == pytest.approx(0.61)
    with pytest.raises(InputError, match=rf"^{table}: no timing of frame 5$"):
        frame_seconds(table, 5)
    table.write_text("s\th:m:s\n1.2\t0:00:01\n")  # a benchmark file, not a timing table
    with pytest.raises(InputError, match=rf"^{table}: unreadable timing table \("):
        frame_seconds(table, 1)
    with pytest.raises(InputError, match="unreadable timing table"):
        frame_seconds(tmp_path / "missing.tsv", 1)
