"""Faults survived, nothing lost: ``kill -9`` of the whole run at a random moment of each
stage, then ``snakemake --unlock && snakemake``, gives the same files, bit for bit, as
an uninterrupted run."""

from __future__ import annotations

import hashlib
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from test_workflow import snakemake, snakemake_command, write_config

pytestmark = pytest.mark.slow

CONFIG = {
    "datasets": {"small": {"synth": {"frames": 4, "cameras": 4, "width": 320, "height": 240}}},
    "hull": {"voxel_size": 0.015},
}

#: Every stage of a synthetic dataset with its model, in the order they first run.
STAGES = (
    "synth",
    "check_frames",
    "hull",
    "model",
    "track",
    "evaluate_frame",
    "export",
    "plots",
)


def digests(workdir: Path) -> dict[str, str]:
    """SHA-256 of every NPZ and PLY under ``results/``."""
    root = workdir / "results"
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.suffix in (".npz", ".ply")
    }


def started(workdir: Path, stage: str) -> int:
    """How many jobs of ``stage`` the current Snakemake log says were started."""
    logs = sorted((workdir / ".snakemake" / "log").glob("*.snakemake.log"))
    if not logs:
        return 0
    # Frame checks, hulls and track jobs have a rule per block of frames
    # (<stage>_<dataset>_<first>_<last>).
    name = rf"{stage}_\w+" if stage in ("check_frames", "hull", "track") else stage
    return len(re.findall(rf"^(?:local)?rule {name}:$", logs[-1].read_text(), re.MULTILINE))


def kill_during(workdir: Path, stage: str, delay: float) -> bool:
    """Run the workflow and kill -9 it (Snakemake and its jobs) ``delay`` seconds after a
    job of ``stage`` starts. False when the run ended before any such job."""
    proc = subprocess.Popen(
        snakemake_command(workdir),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.monotonic() + 300
    while started(workdir, stage) == 0:
        if proc.poll() is not None:
            return False
        assert time.monotonic() < deadline, f"no {stage} job within 300 s"
        time.sleep(0.05)
    time.sleep(delay)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    # A killed Snakemake leaves its lock: users unlock, then rerun (README, "Resuming").
    assert snakemake(workdir, "--unlock").returncode == 0
    return True


def test_kill_9_during_each_stage_loses_nothing(tmp_path: Path):
    reference = tmp_path / "reference"
    write_config(reference, CONFIG)
    run = snakemake(reference)
    assert run.returncode == 0, run.stderr[-3000:]
    expected = digests(reference)
    assert any(k.startswith("small/fit/") for k in expected)

    work = tmp_path / "killed"
    write_config(work, CONFIG)
    rng = np.random.default_rng(14)
    interrupted = [
        stage for stage in STAGES if kill_during(work, stage, float(rng.uniform(0.0, 0.4)))
    ]
    # Most stages are caught mid-run (the last ones can finish before their turn).
    assert len(interrupted) >= 6, interrupted
    rerun = snakemake(work)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert digests(work) == expected
