"""The workflow's own cost: a frame through Snakemake against a frame in memory.

For each sequence, a synthetic dataset (with its model) is made first, untimed; then

* in process: ``perfcap.pipeline.track_sequence`` (model preparation, then hull,
  partition and fit per frame, one process, one core), seconds per frame;
* workflow: ``snakemake --cores 2`` up to the last frame's fit (the dataset's checks, the
  model, the hull jobs, each the hulls of a block of frames, and the chain of track jobs,
  each the partitions and fits of a block of frames),
  wall seconds per frame;

and prints their ratio, with the per-job overhead of the hull and track jobs: the job's
wall time (its ``benchmark:`` file) less the stage's own timer (the sum of a hull job's
frames in its log, a hull job being a block of ``workflow.hull_frames`` frames; the sum
of a track job's frames in its timing table, a block of ``workflow.chain_frames``).
Absolute times differ up to 3x between machines of one kind, and one machine's speed
drifts: the ratio is taken within a pair of runs made one after the other.

Sequences: the demo (jumping jacks, 10 frames, 8 views at 640x480) and 8 views at
1000x1000 (``--frames``, default 30, of the kick).

Each figure is the median of ``--repeat`` pairs of runs (3), the ratio taken within each
pair.

Usage: ``python benchmarks/bench_workflow.py [--frames 30] [--quick] [--chain-frames N]
[--repeat 3]``
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]

#: The stage's own timer in each job's log.
HULL_TIMER = re.compile(r"hull frame \d+: .* in ([0-9.]+) s")


def make_dataset(root: Path, synth: dict) -> Path:
    from perfcap.config import deep_merge, section_defaults
    from perfcap.synth import write_synthetic_dataset

    write_synthetic_dataset(root / "data", deep_merge(section_defaults("synth"), synth))
    return root / "data"


def in_process(path: Path) -> float:
    """Seconds per frame of the whole sequence in one process (model included)."""
    from perfcap.config import section_defaults
    from perfcap.dataset import open_dataset
    from perfcap.pipeline import track_sequence

    dataset = open_dataset(path)
    start = time.perf_counter()
    outputs = list(
        track_sequence(
            dataset,
            model_options=section_defaults("model"),
            hull_options=section_defaults("hull"),
            partition_options=section_defaults("partition"),
            track_options=section_defaults("track"),
        )
    )
    return (time.perf_counter() - start) / (len(outputs) + 1)


def workflow(
    path: Path, work: Path, frames: int, chain: int | None = None
) -> tuple[float, dict[str, list[float]]]:
    """Wall seconds per frame of Snakemake up to the last fit, and per-job overheads
    (``chain``: frames per track job, default the config's)."""
    config: dict = {"datasets": {"bench": {"path": str(path)}}}
    if chain is not None:
        config["workflow"] = {"chain_frames": chain}
    work.mkdir()
    (work / "config.yaml").write_text(yaml.safe_dump(config))
    target = f"results/bench/fit/{frames - 1:06d}.npz"
    cmd = [sys.executable, "-m", "snakemake", "-s", str(REPO / "workflow" / "Snakefile")]
    # The target first: --configfile takes every argument after it.
    cmd += [target, "-d", str(work), "--cores", "2", "--configfile", str(work / "config.yaml")]
    start = time.perf_counter()
    run = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if run.returncode != 0:
        sys.exit(run.stderr[-3000:])
    overhead: dict[str, list[float]] = {"hull": [], "track": []}
    results = work / "results" / "bench"
    # A hull job is a block of frames too: its own time is the sum of its frames' timers.
    for tsv in sorted((results / "benchmarks" / "hull").glob("*.tsv")):
        log = (results / "logs" / "hull" / f"{tsv.stem}.log").read_text()
        carved = [float(seconds) for seconds in HULL_TIMER.findall(log)]
        if carved:
            overhead["hull"].append(job_seconds(tsv) - sum(carved))
    # A track job is a block of frames: its own time is the sum of its frames' seconds.
    for tsv in sorted((results / "benchmarks" / "track").glob("*.tsv")):
        table = results / "timing" / f"track_{tsv.stem}.tsv"
        frames_s = [float(line.split("\t")[2]) for line in table.read_text().splitlines()[1:]]
        overhead["track"].append(job_seconds(tsv) - sum(frames_s))
    return wall / frames, overhead


def job_seconds(tsv: Path) -> float:
    """A job's wall seconds from its Snakemake benchmark file."""
    return float(tsv.read_text().splitlines()[1].split("\t")[0])


def measure(name: str, synth: dict, chain: int | None = None, repeat: int = 3) -> None:
    """Print the sequence's in-process and workflow seconds per frame and their ratio,
    over ``repeat`` pairs of runs (in process, then workflow: each ratio is taken within
    its pair, so a drift of the machine's speed between pairs does not move it)."""
    memory, flow, overhead = [], [], {"hull": [], "track": []}
    with tempfile.TemporaryDirectory(prefix="bench_workflow_") as tmp:
        root = Path(tmp)
        path = make_dataset(root, synth)
        for i in range(repeat):
            memory.append(in_process(path))
            seconds, jobs = workflow(path, root / f"work{i}", synth["frames"], chain)
            flow.append(seconds)
            for stage, values in jobs.items():
                overhead[stage] += values
    ratio = np.array(flow) / np.array(memory)
    print(
        f"\n{name}: {synth['frames']} frames, {synth['cameras']} views at "
        f"{synth['width']}x{synth['height']} ({synth['motion']}), median of {repeat} pairs"
    )
    print(f"  in process (model, hull, partition, track)  {np.median(memory):6.2f} s per frame")
    print(f"  snakemake --cores 2 to the last fit          {np.median(flow):6.2f} s per frame")
    print(
        f"  workflow / in process                        {np.median(ratio):6.2f} "
        f"(pairs {', '.join(f'{r:.2f}' for r in ratio)})"
    )
    for stage, values in overhead.items():
        print(
            f"  per-job overhead, {stage:<6} median {np.median(values):5.2f} s, "
            f"max {np.max(values):5.2f} s over {len(values)} jobs"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30, help="frames of the 1000x1000 run")
    parser.add_argument("--quick", action="store_true", help="the demo only")
    parser.add_argument(
        "--chain-frames", type=int, help="frames per track job (default: the config's, 10)"
    )
    parser.add_argument("--repeat", type=int, default=3, help="pairs of runs per sequence")
    args = parser.parse_args()
    demo = {"motion": "jumping_jacks", "frames": 10, "cameras": 8, "width": 640, "height": 480}
    measure("demo", demo, args.chain_frames, args.repeat)
    if not args.quick:
        large = {"motion": "kick", "frames": args.frames, "cameras": 8}
        measure("large", {**large, "width": 1000, "height": 1000}, args.chain_frames, args.repeat)


if __name__ == "__main__":
    main()
