"""Tracking accuracy and speed on synthetic sequences with ground truth.

Usage: ``python benchmarks/bench_track.py [--motions jumping_jacks,kick] [--frames 30]
[--views 8] [--width 1024 --height 768] [--methods huang2013,cagniart2010] [--noise]
[--set track.KEY=VALUE ...]``

Prints, per motion and method: mean joint error (14 joints, mm), mean and p95 surface
error (mm), bone-length standard deviation (cm, worst part), seconds per frame of the
track stage (without process start) with its E-step / assembly / solve breakdown,
iterations per frame and the statuses.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import yaml

from perfcap.config import section_defaults
from perfcap.dataset import open_dataset
from perfcap.evaluate import bone_lengths_by_part, joint_error, surface_error
from perfcap.io import read_mesh
from perfcap.pipeline import track_sequence
from perfcap.synth import write_synthetic_dataset


def make_dataset(root: Path, motion: str, args) -> Path:
    out = root / (
        f"{motion}_{args.views}v_{args.width}x{args.height}_{args.frames}f"
        f"{'_noisy' if args.noise else ''}"
    )
    if (out / "dataset.json").exists():
        return out
    p = section_defaults("synth")
    p.update(motion=motion, frames=args.frames, width=args.width, height=args.height)
    if args.views == 4:
        p["rig"] = "humaneva"
    else:
        p["cameras"] = args.views
    if motion == "bvh":
        p["bvh"] = args.bvh
        p["bvh_start"] = 600
    if args.noise:
        p["noise"].update(blobs=3, blob_radius_px=10.0, holes=3, hole_radius_px=6.0)
    write_synthetic_dataset(out, p, name=out.name)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--motions", default="jumping_jacks,kick,arms_cross")
    parser.add_argument("--methods", default="huang2013,cagniart2010")
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--views", type=int, default=8)
    parser.add_argument("--width", type=int, default=1024)
    parser.add_argument("--height", type=int, default=768)
    parser.add_argument("--noise", action="store_true", help="blobs and holes in every view")
    parser.add_argument(
        "--bvh", default=str(Path(__file__).parents[2] / "shared/data/cmu/01_01.bvh")
    )
    parser.add_argument("--workdir", help="keep the synthetic datasets here and reuse them")
    parser.add_argument("--set", action="append", default=[], metavar="track.KEY=VALUE")
    args = parser.parse_args()
    overrides: dict[str, dict] = {"track": {}, "partition": {}, "hull": {}, "model": {}}
    for item in args.set:
        key, _, value = item.partition("=")
        section, _, name = key.partition(".")
        overrides[section][name] = yaml.safe_load(value)
    root = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="bench_track_"))
    root.mkdir(parents=True, exist_ok=True)
    header = (
        f"{'motion':<14}{'method':<14}{'joint mm':>9}{'surf mm':>9}{'p95 mm':>8}{'bone cm':>8}"
        f"{'s/frame':>9}{'e-step':>8}{'assem':>7}{'solve':>7}{'iters':>6}  status"
    )
    print(
        f"{args.frames} frames, {args.views} views, {args.width}x{args.height}"
        f"{', noisy' if args.noise else ''}; overrides {overrides}"
    )
    print(header)
    for motion in args.motions.split(","):
        ds = open_dataset(make_dataset(root, motion, args))
        _, gt = ds.groundtruth_joints()
        for method in args.methods.split(","):
            jerr, smean, sp95, secs, parts, iters, statuses, joints = [], [], [], [], [], [], [], []
            track_opts = {"method": method, **overrides["track"]}
            for out in track_sequence(
                ds,
                model_options=overrides["model"] or None,
                hull_options=overrides["hull"] or None,
                partition_options=overrides["partition"] or None,
                track_options=track_opts,
            ):
                fit = out.fit
                jerr.append(joint_error(fit.state.joints, gt[out.frame]))
                tv, tf, _ = read_mesh(ds.groundtruth_mesh_path(out.frame))
                m, p = surface_error(fit.vertices, tv, tf)
                smean.append(m)
                sp95.append(p)
                secs.append(fit.seconds)
                parts.append([fit.timings.get(k, 0.0) for k in ("e_step", "assembly", "solve")])
                iters.append(fit.iterations)
                statuses.append(fit.status)
                joints.append(fit.state.joints)
            bones = bone_lengths_by_part(np.array(joints))
            bone_sd = max(float(np.std(v)) for v in bones.values())
            br = np.median(np.array(parts), axis=0)
            names, counts = np.unique(statuses, return_counts=True)
            print(
                f"{motion:<14}{method:<14}{1000 * np.mean(jerr):9.1f}{1000 * np.mean(smean):9.1f}"
                f"{1000 * np.mean(sp95):8.1f}{100 * bone_sd:8.2f}{np.median(secs):9.3f}"
                f"{br[0]:8.3f}{br[1]:7.3f}{br[2]:7.3f}{np.mean(iters):6.1f}  "
                + ", ".join(f"{n} {c}" for n, c in zip(names, counts, strict=True)),
                flush=True,
            )
            last, first = np.mean(jerr[-10:]), np.mean(jerr[:10])
            if len(jerr) >= 30:
                print(f"{'':<28}drift: last-10 / first-10 joint error = {last / first:.2f}")


if __name__ == "__main__":
    main()
