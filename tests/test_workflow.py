"""The Snakemake workflow as users run it: the CLI on a small config in a scratch folder."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]


def snakemake_command(workdir: Path, *args: str, cores: int = 2) -> list[str]:
    """The command line users type, pointed at a scratch folder and its config."""
    snakefile = str(REPO / "workflow" / "Snakefile")
    cmd = [sys.executable, "-m", "snakemake", "-s", snakefile, "-d", str(workdir)]
    return [*cmd, "--cores", str(cores), "--configfile", str(workdir / "config.yaml"), *args]


def snakemake(workdir: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        snakemake_command(workdir, *args), capture_output=True, text=True, timeout=600
    )


def write_config(workdir: Path, config: dict) -> None:
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / "config.yaml").write_text(yaml.safe_dump(config))


# Five frames of the demo's motion and rig at 640x480: the tracking issue's bars hold.
TINY = {
    "datasets": {
        "tiny": {"synth": {"frames": 5, "cameras": 8, "width": 640, "height": 480}},
    }
}
FRAMES = 5


def test_tiny_synthetic_run(tmp_path: Path):
    write_config(tmp_path, TINY)
    run = snakemake(tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    summary = (tmp_path / "results" / "tiny" / "check.txt").read_text()
    assert "frames    0-4 (5 frames" in summary and "cameras   8 at 640x480" in summary
    assert (tmp_path / "results" / "tiny" / "benchmarks" / "synth.tsv").is_file()
    assert (tmp_path / "results" / "tiny" / "logs" / "synth.log").read_text().strip()
    from perfcap.fit import load_fit

    statuses = [
        load_fit(tmp_path / f"results/tiny/fit/{f:06d}.npz")["status"] for f in range(FRAMES)
    ]
    assert statuses[0] == "reference" and all(s in ("ok", "retried") for s in statuses[1:])
    # The five frames are one track job (workflow.chain_frames 10): its benchmark, its
    # log with every frame's lines, and its table of seconds per frame.
    block = "000000-000004"
    assert (tmp_path / f"results/tiny/benchmarks/track/{block}.tsv").is_file()
    log = (tmp_path / f"results/tiny/logs/track/{block}.log").read_text()
    for f in range(1, FRAMES):
        assert f"track frame {f}:" in log
    timing = pd.read_csv(tmp_path / f"results/tiny/timing/track_{block}.tsv", sep="\t")
    assert list(timing["frame"]) == list(range(FRAMES)) and timing["seconds"].gt(0).all()
    summary = json.loads((tmp_path / "results/tiny/eval/summary.json").read_text())
    assert summary["frames"] == FRAMES and summary["status"]["reference"] == 1
    # Measured over the 4 tracked frames: joints 1.2 mm, surface 0.9 mm, overlap 1.1 %
    # (bounds about 2.5x); the reference frame is reported apart.
    assert summary["metrics"]["joint_mm"]["mean"] < 3.0
    assert summary["metrics"]["surface_mm"]["mean"] < 2.2
    assert summary["metrics"]["overlap_pct"]["mean"] < 2.8
    assert summary["reference"]["frame"] == 0 and summary["reference"]["joint_mm"] == 0.0
    # A frame's partition and fit are one job (its benchmark: "track").
    assert set(summary["seconds"]) >= {"synth", "model", "hull", "track"}
    assert not (tmp_path / "results" / "tiny" / "benchmarks" / "partition").exists()
    from perfcap.model import load_model
    from perfcap.partition import load_targets

    model = load_model(tmp_path / "results" / "tiny" / "model.npz")
    reference = load_targets(tmp_path / "results" / "tiny" / "targets" / "000000.npz")
    np.testing.assert_array_equal(reference["points"], model.vertices)
    np.testing.assert_array_equal(reference["part"], model.labels)
    assert "partition frame 2:" in log and "frame 2: partition" in log
    metrics = pd.read_csv(tmp_path / "results/tiny/eval/metrics.csv")
    assert len(metrics) == FRAMES and list(metrics.columns[:2]) == ["frame", "status"]
    bones = metrics[[c for c in metrics.columns if c.startswith("bone_")]]
    # Measured 0.0013 cm (the rigid-skeleton term keeps bone lengths, by design).
    assert len(bones.columns) == 10 and bones.std(ddof=0).max() < 0.004  # cm
    for name in ("error_curves.png", "bone_lengths.png", "animation.gif", "overlay_000001.png"):
        assert (tmp_path / "results/tiny/plots" / name).stat().st_size > 1000, name
    export = tmp_path / "results/tiny/export"
    assert {p.name for p in export.iterdir()} >= {"skeleton.bvh", "joints.csv", "mesh.glb"}
    report = snakemake(tmp_path, "--report", str(tmp_path / "report.html"))
    assert report.returncode == 0, report.stderr[-2000:]
    assert (tmp_path / "report.html").stat().st_size > 100_000
    # Nothing to do on a second run.
    again = snakemake(tmp_path, "-n")
    assert again.returncode == 0 and "Nothing to be done" in again.stdout + again.stderr


def test_bad_config_is_one_clear_line(tmp_path: Path):
    write_config(tmp_path, {"datasets": {"tiny": {"synth": {"frames": -1}}}})
    run = snakemake(tmp_path, "-n")
    assert run.returncode != 0
    assert "config: datasets.tiny.synth.frames: -1 is less than the minimum of 1" in (
        run.stdout + run.stderr
    )


def test_bad_dataset_fails_in_check_naming_the_file(tmp_path: Path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "dataset.json").write_text('{"name": "x", "format_version": 1, "frames": [0, 1]}')
    (data / "cameras.json").write_text('{"units": "m", "cameras": []}')
    write_config(tmp_path, {"datasets": {"rec": {"path": str(data)}}})
    run = snakemake(tmp_path)
    assert run.returncode != 0
    log = (tmp_path / "results" / "rec" / "logs" / "check" / "dataset.log").read_text()
    assert f"{data / 'cameras.json'}: 'cameras' must be a non-empty list" in log
    assert "Traceback" not in log


def recorded(root: Path, frames: int = 4) -> Path:
    """A small recorded dataset in the native layout (rendered once, then read in place)."""
    from perfcap.config import section_defaults
    from perfcap.synth import write_synthetic_dataset

    p = section_defaults("synth")
    p.update(frames=frames, cameras=4, width=320, height=240)
    write_synthetic_dataset(root, p, name=root.name)
    return root


def planned_outputs(workdir: Path) -> set[str]:
    """The outputs of every job a dry run would run."""
    dry = snakemake(workdir, "-n")
    assert dry.returncode == 0, dry.stderr[-2000:]
    return {
        path.strip()
        for line in (dry.stdout + dry.stderr).splitlines()
        if line.strip().startswith("output:")
        for path in line.split("output:", 1)[1].split(",")
    }


def test_a_failing_check_stops_the_run_before_any_stage(tmp_path: Path):
    data = recorded(tmp_path / "rec")
    bad = sorted((data / "silhouettes").iterdir())[1] / "000002.png"
    bad.write_bytes(b"not a png")
    write_config(tmp_path, {"datasets": {"rec": {"path": str(data)}}})
    run = snakemake(tmp_path)
    assert run.returncode != 0
    assert f"{bad}: unreadable image" in run.stdout + run.stderr
    results = tmp_path / "results" / "rec"
    assert not (results / "model.npz").exists()
    assert not list(results.glob("hull/*.ply"))


def test_a_corrected_silhouette_reruns_its_frame_and_what_follows(tmp_path: Path):
    data = recorded(tmp_path / "rec")
    # Track jobs of two frames: frames 0-1, then 2-3.
    config = {"datasets": {"rec": {"path": str(data)}}, "hull": {"voxel_size": 0.015}}
    write_config(tmp_path, {**config, "workflow": {"chain_frames": 2}})
    assert snakemake(tmp_path).returncode == 0
    assert planned_outputs(tmp_path) == set()
    changed = sorted((data / "silhouettes").iterdir())[2] / "000002.png"
    image = cv2.imread(str(changed), cv2.IMREAD_UNCHANGED)
    image[0, 0] = 255 - image[0, 0]
    cv2.imwrite(str(changed), image)
    planned = planned_outputs(tmp_path)
    # Frame 2's block (frames 2-3) is checked again: its hulls and what follows rerun.
    hulls = {o for o in planned if "/hull/" in o}
    assert hulls == {"results/rec/hull/000002.ply", "results/rec/hull/000003.ply"}
    checked = {o for o in planned if "/check/0" in o}
    assert checked == {"results/rec/check/000002.txt", "results/rec/check/000003.txt"}
    assert "results/rec/check.txt" in planned
    assert not any("model.npz" in o for o in planned)
    tracked = {
        o[len("results/rec/fit/") :][:6] for o in planned if o.startswith("results/rec/fit/")
    }
    assert tracked == {"000002", "000003"}
    assert any(o.startswith("results/rec/eval/frames/000003") for o in planned)
    assert not any(o.startswith("results/rec/eval/frames/000001") for o in planned)


def test_missing_views_stop_the_dataset_or_are_skipped_without_losing_the_track(tmp_path: Path):
    """A view missing for frames 3-5 and a corrupt silhouette in frame 6: named by the
    check under the default policy; skipped, and the track kept, with ``skip``."""
    from perfcap.config import section_defaults
    from perfcap.synth import write_synthetic_dataset

    data = tmp_path / "rec"
    p = section_defaults("synth")
    p.update(frames=8, cameras=8, width=320, height=240)
    write_synthetic_dataset(data, p, name="rec")
    views = sorted((data / "silhouettes").iterdir())
    for frame in (3, 4, 5):
        (views[3] / f"{frame:06d}.png").unlink()
    corrupt = views[5] / "000006.png"
    corrupt.write_bytes(b"\x89PNG truncated")

    write_config(tmp_path, {"datasets": {"rec": {"path": str(data)}}})
    run = snakemake(tmp_path)
    assert run.returncode != 0
    log = (tmp_path / "results/rec/logs/check/000000-000007.log").read_text()
    missing = views[3] / "000003.png"
    assert f"camera {views[3].name}, frame 3: {missing}: silhouette file not found" in log
    assert not (tmp_path / "results/rec/model.npz").exists()

    write_config(tmp_path, {"datasets": {"rec": {"path": str(data), "missing_views": "skip"}}})
    run = snakemake(tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    table = pd.read_csv(tmp_path / "results/rec/eval/metrics.csv", keep_default_na=False)
    assert list(table["views"]) == [8, 8, 8, 7, 7, 7, 7, 8]
    assert list(table["missing_views"][3:6]) == [views[3].name] * 3
    assert table["missing_views"][6] == views[5].name
    assert set(table["status"][1:]) <= {"ok", "retried"}
    joint = table["joint_mm"].to_numpy(dtype=float)
    # Measured: 1.2-2.4 mm on every frame, with or without the missing view.
    assert joint[1:].max() < 6.0
    summary = json.loads((tmp_path / "results/rec/eval/summary.json").read_text())
    assert summary["frames_with_missing_views"] == 4


SMALL = {
    "datasets": {
        "small": {"synth": {"frames": 6, "cameras": 4, "width": 320, "height": 240}},
    },
    "hull": {"voxel_size": 0.015},
}


def test_changed_track_parameter_reruns_tracking_not_hulls(tmp_path: Path):
    write_config(tmp_path, SMALL)
    assert snakemake(tmp_path).returncode == 0
    changed = {**SMALL, "track": {"lambda_r": 2.0}}
    write_config(tmp_path, changed)
    dry = snakemake(tmp_path, "-n", "--quiet", "rules")
    assert dry.returncode == 0, dry.stderr[-2000:]
    text = dry.stdout + dry.stderr
    assert "track" in text and "evaluate" in text
    for rule in ("synth", "model", "hull "):
        assert f"\n{rule}" not in text.replace("hull\t", "hull "), text
    # Rerunning a single stage by hand: forcing one frame's hull reruns only what it feeds.
    forced = snakemake(tmp_path, "-n", "--forcerun", "results/small/hull/000003.ply")
    assert "results/small/hull/000003.ply" in forced.stdout + forced.stderr


def test_interrupted_run_resumes(tmp_path: Path):
    """Kill Snakemake during tracking; the rerun keeps finished frames and completes."""
    import signal
    import time

    write_config(tmp_path, SMALL)
    proc = subprocess.Popen(
        snakemake_command(tmp_path, cores=1),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    fits = tmp_path / "results" / "small" / "fit"
    deadline = time.monotonic() + 300
    while not (fits / "000002.npz").exists():
        assert proc.poll() is None, "snakemake finished before it could be interrupted"
        assert time.monotonic() < deadline
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = {p.name: p.stat().st_ino for p in fits.glob("*.npz")}
    assert "000005.npz" not in done
    # No half-written file is left looking complete: every NPZ present loads.
    from perfcap.fit import load_fit

    for name in done:
        load_fit(fits / name)
    # A killed Snakemake leaves its lock: users unlock, then rerun (README, "Resuming").
    assert snakemake(tmp_path, "--unlock").returncode == 0
    rerun = snakemake(tmp_path)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    after = {p.name: p.stat().st_ino for p in fits.glob("*.npz")}
    assert set(after) == {f"{f:06d}.npz" for f in range(6)}
    # The six frames are one track job: Snakemake reran it, and it took back the frames
    # finished before the kill (the same files, not fitted again: a fit is written to a
    # new file and renamed).
    kept = [name for name in done if after[name] == done[name]]
    assert "000000.npz" in kept and "000001.npz" in kept
    log = (tmp_path / "results/small/logs/track/000000-000005.log").read_text()
    assert "frame 1: taken back from the interrupted run" in log
    assert not (tmp_path / "results/small/.resume").exists()
    assert (tmp_path / "results" / "small" / "eval" / "summary.json").is_file()


def test_two_datasets_side_by_side_with_overrides(tmp_path: Path):
    """Two datasets in one config; one overrides the tracking method."""
    from perfcap.fit import load_fit

    small = {"frames": 3, "cameras": 4, "width": 320, "height": 240}
    config = {
        "datasets": {
            "a": {"synth": small},
            "b": {
                "synth": {**small, "motion": "kick"},
                "overrides": {"track": {"method": "cagniart2010"}},
            },
        },
        "hull": {"voxel_size": 0.015},
    }
    write_config(tmp_path, config)
    run = snakemake(tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    for ds, method in (("a", "huang2013"), ("b", "cagniart2010")):
        assert (tmp_path / f"results/{ds}/eval/summary.json").is_file()
        assert (tmp_path / f"results/{ds}/export/skeleton.bvh").is_file()
        assert load_fit(tmp_path / f"results/{ds}/fit/000002.npz")["method"] == method
    # Every frame's job writes its partition; cagniart2010 fits the hull itself.
    assert (tmp_path / "results/a/targets/000002.npz").is_file()
    assert (tmp_path / "results/b/targets/000002.npz").is_file()


def test_slurm_profile_dry_run(tmp_path: Path):
    """The SLURM profile parses and plans the run (submitting needs a cluster; the live
    test is described in README.md)."""
    import importlib.util

    import pytest

    if importlib.util.find_spec("snakemake_executor_plugin_slurm") is None:
        pytest.skip("snakemake-executor-plugin-slurm is not installed")
    profile = yaml.safe_load((REPO / "workflow/profiles/slurm/profile.yaml").read_text())
    assert profile["executor"] == "slurm" and profile["slurm-status-command"] == "squeue"
    write_config(tmp_path, {"datasets": {"mini": {"synth": {"frames": 3, "cameras": 4}}}})
    dry = subprocess.run(
        [
            *snakemake_command(tmp_path, "-n"),
            "--workflow-profile",
            str(REPO / "workflow/profiles/slurm"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert dry.returncode == 0, dry.stderr[-2000:]
    assert "Group job chain" in dry.stdout + dry.stderr  # the track chain: one submission


def test_a_dataset_without_model_is_registered_and_a_held_out_view_scored(tmp_path: Path):
    """No model/ folder: the register rule fits the built-in body to frame 0; cam03 is
    left out of every fitting stage and scored apart."""
    from perfcap.hull import read_hull

    synth = {
        "frames": 4,
        "cameras": 8,
        "width": 640,
        "height": 480,
        "motion": "jumping_jacks",
        "start": 20,
        "model": False,
        "shape": {"gender": 0.15, "weight": 0.7, "stature": 1.56, "thigh": 1.08},
    }
    config = {
        "datasets": {
            "reg": {"synth": synth, "overrides": {"evaluate": {"holdout_views": ["cam03"]}}}
        }
    }
    write_config(tmp_path, config)
    run = snakemake(tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    res = tmp_path / "results" / "reg"
    assert not (res / "dataset" / "model").exists()
    for name in ("mesh.ply", "skeleton.json", "skinning.npz", "subject.npz", "register.json"):
        assert (res / "model" / name).is_file(), name
    info = json.loads((res / "model" / "register.json").read_text())
    assert "cam03" not in info["overlap_pct"] and len(info["overlap_pct"]) == 7
    assert info["shape_frames"] == [0, 3]  # register.shape_stride 3: frame 3's hull was read
    assert info["shape"]["stature"] == pytest.approx(1.56, abs=0.06)
    assert (res / "plots" / "register.png").stat().st_size > 10_000
    assert (res / "benchmarks" / "register.tsv").is_file()
    assert "cam03" not in read_hull(res / "hull" / "000001.ply").views_used
    summary = json.loads((res / "eval" / "summary.json").read_text())
    metrics = summary["metrics"]
    # Measured: joint 2.5 mm (2.2 mm with the shape of frame 0 alone; 5-7 mm before the
    # registration's late hull term and its shape prior from the silhouettes' residuals),
    # surface 1.2 mm, fitted overlap 1.4 %, cam03 2.1 % (the registration and tracking
    # never saw it).
    assert metrics["joint_mm"]["mean"] < 6.0
    assert metrics["surface_mm"]["mean"] < 3.5
    assert metrics["overlap_pct"]["mean"] < 3.0
    assert metrics["holdout_overlap"]["mean"] < 4.0
    table = pd.read_csv(res / "eval" / "metrics.csv")
    assert np.allclose(table["holdout_overlap"], table["overlap_cam03"])
    fitted = [c for c in table.columns if c.startswith("overlap_cam") and c != "overlap_cam03"]
    assert np.allclose(table["overlap_pct"], table[fitted].mean(axis=1), atol=1e-3)


CRANE = REPO.parent / "shared" / "data" / "vlasic_crane"


@pytest.mark.skipif(
    not (CRANE / "calibration").is_dir(), reason=f"the crane sequence is not at {CRANE}"
)
def test_the_real_crane_tracks_from_calibration_and_silhouettes_alone(tmp_path: Path):
    """Frames 0-19 of Vlasic et al.'s crane: only P matrices and silhouettes; Camera1
    held out (the honest figure: nothing optimised its overlap)."""
    config = {
        "datasets": {
            "crane": {
                "path": str(CRANE),
                "format": "vlasic",
                "overrides": {"evaluate": {"holdout_views": ["Camera1"]}},
            }
        }
    }
    write_config(tmp_path, config)
    run = snakemake(tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    summary = json.loads((tmp_path / "results/crane/eval/summary.json").read_text())
    assert summary["frames"] == 20
    assert set(summary["status"]) <= {"reference", "ok", "retried", "reregistered"}
    metrics = summary["metrics"]
    # Measured (benchmarks/bench_register.py): the seven fitted views 2.82 %, Camera1
    # 6.60 % (6.70 % with the shape of frame 0 alone, 7.61 % before the registration's
    # late hull term held only vertices outside the hull, 8.52 % before each tracked
    # surface was refined toward the silhouettes).
    # The bars: < 4 % fitted (all 8 views fitted: 2.89 %), Camera1 < 8 %. The
    # run is deterministic (seeded, single-threaded solves), so the bar itself is the
    # bound.
    assert metrics["overlap_pct"]["mean"] < 4.0
    assert metrics["holdout_overlap"]["mean"] < 8.0
    registered = json.loads((tmp_path / "results/crane/model/register.json").read_text())
    assert registered["mean_overlap_pct"] < 4.5


def test_track_check_and_hull_jobs_cover_the_frames_in_blocks(tmp_path: Path):
    """workflow.chain_frames cuts 25 frames into blocks of 10, 10 and 5 (a check job and a
    track job each), and workflow.hull_frames each of those into hull jobs (5, 5; 5, 5;
    5 by default, 4, 4, 2 with 4); 1 gives a job per frame. No group locally
    (workflow.chain_group)."""

    def planned(chain: int, hull: int | None = None) -> tuple[list[str], str]:
        config = {"datasets": {"long": {"synth": {"frames": 25}}}, "workflow": {}}
        config["workflow"]["chain_frames"] = chain
        if hull is not None:
            config["workflow"]["hull_frames"] = hull
        write_config(tmp_path, config)
        dry = snakemake(tmp_path, "-n")
        assert dry.returncode == 0, dry.stderr[-2000:]
        text = dry.stdout + dry.stderr
        pattern = r"^\s*rule ((?:track|check_frames|hull)_\w+):"
        return sorted(set(re.findall(pattern, text, re.M))), text

    rules, text = planned(10)
    blocks = ("0_9", "10_19", "20_24")
    hulls = ("0_4", "5_9", "10_14", "15_19", "20_24")
    assert rules == sorted(
        [f"check_frames_long_{b}" for b in blocks]
        + [f"track_long_{b}" for b in blocks]
        + [f"hull_long_{b}" for b in hulls]
    )
    assert "Group job" not in text
    rules, _ = planned(10, 4)
    hulls = ("0_3", "4_7", "8_9", "10_13", "14_17", "18_19", "20_23", "24_24")
    assert sorted(r for r in rules if r.startswith("hull_")) == sorted(
        f"hull_long_{b}" for b in hulls
    )
    rules, _ = planned(1)
    assert sorted(r for r in rules if r.startswith("track_")) == sorted(
        f"track_long_{f}_{f}" for f in range(25)
    )
    # The first frame's hull alone is made for nothing (its fit is the model): not made.
    assert sorted(r for r in rules if r.startswith("hull_")) == sorted(
        f"hull_long_{f}_{f}" for f in range(1, 25)
    )
