"""Wall time of the whole demo workflow with ``--cores 2``, overall and per frame.

Usage: ``python benchmarks/bench_workflow.py [--frames 10] [--cameras 8] [--width 640
--height 480] [--cores 2]``. Runs Snakemake in a fresh folder on a synthetic dataset
(the demo's settings unless changed) and prints the wall time, the seconds per frame
including Snakemake's per-job overhead, and the seconds per job of each stage from the
`benchmark:` files (via ``eval/summary.json``). Target: under 3 s per frame overall.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--cameras", type=int, default=8)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--cores", type=int, default=2)
    parser.add_argument("--motion", default="jumping_jacks")
    args = parser.parse_args()
    synth = {
        "motion": args.motion,
        "frames": args.frames,
        "cameras": args.cameras,
        "width": args.width,
        "height": args.height,
    }
    with tempfile.TemporaryDirectory(prefix="bench_workflow_") as tmp:
        work = Path(tmp)
        (work / "config.yaml").write_text(yaml.safe_dump({"datasets": {"bench": {"synth": synth}}}))
        cmd = [sys.executable, "-m", "snakemake", "-s", str(REPO / "workflow" / "Snakefile")]
        cmd += [
            "-d",
            str(work),
            "--cores",
            str(args.cores),
            "--configfile",
            str(work / "config.yaml"),
        ]
        start = time.perf_counter()
        run = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - start
        if run.returncode != 0:
            sys.exit(run.stderr[-3000:])
        summary = json.loads((work / "results/bench/eval/summary.json").read_text())
    print(
        f"demo workflow: {args.frames} frames, {args.cameras} views, {args.width}x{args.height}, "
        f"--cores {args.cores}"
    )
    print(
        f"wall {wall:.1f} s, {wall / args.frames:.2f} s per frame (all stages, Snakemake included)"
    )
    print(f"{'stage':<12}{'jobs':>5}{'mean s':>9}{'max s':>8}{'total s':>9}{'max RSS MB':>12}")
    for stage, row in summary["seconds"].items():
        print(
            f"{stage:<12}{row['jobs']:>5}{row['mean_s']:9.2f}{row['max_s']:8.2f}"
            f"{row['total_s']:9.1f}{row['max_rss_mb']:12.0f}"
        )


if __name__ == "__main__":
    main()
