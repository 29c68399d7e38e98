"""Time the synth stage: seconds per frame for posing, rendering and writing.

Usage: ``python benchmarks/bench_synth.py [--frames 100] [--cameras 8] [--width 1024]
[--height 768] [--motion jumping_jacks]``. Runs on one core (the stage is single-threaded)
and prints a table; the target is a 100-frame 8-view 1024x768 sequence in under 60 s.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time

from perfcap.config import section_defaults
from perfcap.synth import write_synthetic_dataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--cameras", type=int, default=8)
    parser.add_argument("--width", type=int, default=1024)
    parser.add_argument("--height", type=int, default=768)
    parser.add_argument("--motion", default="jumping_jacks")
    args = parser.parse_args()
    params = section_defaults("synth")
    params.update(
        frames=args.frames,
        cameras=args.cameras,
        width=args.width,
        height=args.height,
        motion=args.motion,
    )
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        timings = write_synthetic_dataset(tmp, params, name="bench")
        wall = time.perf_counter() - start
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    n = args.frames
    print(f"synth: {n} frames, {args.cameras} views, {args.width}x{args.height}, {args.motion}")
    print(f"{'part':<10} {'total s':>9} {'s/frame':>9}")
    for key in ("pose", "render", "write", "total"):
        print(f"{key:<10} {timings[key]:9.2f} {timings[key] / n:9.4f}")
    print(f"{'wall':<10} {wall:9.2f} {wall / n:9.4f}")
    print(f"peak RSS {peak_mb:.0f} MB")


if __name__ == "__main__":
    main()
