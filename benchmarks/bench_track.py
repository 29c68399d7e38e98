"""Tracking accuracy and speed on synthetic sequences with ground truth.

Usage::

    python benchmarks/bench_track.py [--motions jumping_jacks,kick,arms_cross,bvh]
        [--frames 30] [--views 8] [--width 1024 --height 768] [--noise]
        [--methods huang2013,cagniart2010] [--set SECTION.KEY=VALUE ...]
        [--suite issue] [--sweep-patches 100,200,300,400] [--sweep-targets 0.05,...]
        [--workdir DIR]

Per motion and method it prints: mean joint error (14 joints, mm), mean and p95 surface
error (mm), silhouette overlap error (the fitted mesh rendered into every view against
the observed silhouettes, %), the largest per-part bone-length standard deviation (cm),
the median seconds per frame of the track stage (inside the process: the fit and the
refinement of its surface) with its E-step / silhouette term / assembly / solve /
refinement split, iterations per frame, the drift ratio (mean
joint error of the last 10 frames over the first 10) and the statuses.

``--suite issue`` runs the tables of the tracking issue: clean 8-view sequences,
noisy 4-view sequences (blobs and holes) and a 100-frame drift check.
``--suite fast`` runs fast clips (boxing, kick and jumping jacks, ``--fast-motions``, at
``--speed`` times their pace, 1.5 by default) on 8 clean and 4 noisy views and prints,
per clip, the true hands' and feet's fastest motion (cm per frame), the mean error of
the wrists and ankles apart from the other joints, the longest run of frames with some
joint more than 10 cm off, the share of the observed silhouettes that the fit leaves
uncovered, the median and the mean seconds per frame of the track stage (the mean
carries the frames whose lost limb was searched for, ``track.recover_limbs``) and the
statuses (``limb-recovered``: frames fitted again from a limb found again).
``--sweep-patches`` and ``--sweep-targets`` (``partition.keep_fraction`` values) time
the track stage against the number of patches and of targets.

Synthetic datasets are cached in ``--workdir`` by motion, views, size, frames and noise.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from perfcap.config import section_defaults
from perfcap.dataset import open_dataset
from perfcap.evaluate import bone_lengths_by_part, joint_error, overlap_errors, surface_error
from perfcap.io import read_mesh
from perfcap.pipeline import track_sequence
from perfcap.render import render_silhouette
from perfcap.silhouette import distance_fields
from perfcap.skeleton import JOINT_NAMES, PART_NAMES
from perfcap.stages import frame_masks
from perfcap.synth import write_synthetic_dataset

#: The timed parts of a frame's track stage (``FitResult.timings``).
PARTS = ("e_step", "silhouette", "assembly", "solve", "refine")

HEADER = (
    f"{'motion':<14}{'method':<14}{'joint mm':>9}{'surf mm':>8}{'p95 mm':>8}{'overlap %':>10}"
    f"{'bone cm':>8}{'s/frame':>8}{'e-step':>7}{'silh':>7}{'assem':>7}{'solve':>7}{'refine':>7}"
    f"{'iters':>6}"
    f"{'drift':>6}  status"
)


def make_dataset(
    root: Path, motion: str, frames: int, views: int, size, noise: bool, bvh, speed: float = 1.0
):
    """The cached synthetic dataset of a motion (rendered on first use)."""
    width, height = size
    pace = f"_x{speed:g}" if speed != 1.0 else ""
    out = root / f"{motion}{pace}_{views}v_{width}x{height}_{frames}f{'_noisy' if noise else ''}"
    if (out / "dataset.json").exists():
        return out
    p = section_defaults("synth")
    p.update(motion=motion, frames=frames, width=width, height=height, speed=speed)
    if views == 4:
        p["rig"] = "humaneva"
    else:
        p["cameras"] = views
    if motion == "bvh":
        p["bvh"] = bvh
        p["bvh_start"] = 600
    if noise:
        p["noise"].update(blobs=3, blob_radius_px=10.0, holes=3, hole_radius_px=6.0)
    write_synthetic_dataset(out, p, name=out.name)
    return out


def evaluate_sequence(ds, method: str, overrides: dict, overlap: bool = True) -> dict:
    """Track a whole dataset and measure it against its ground truth."""
    _, truth = ds.groundtruth_joints()
    faces = ds.model().faces
    rows = {k: [] for k in ("joint", "surf", "p95", "overlap", "secs", "parts", "iters")}
    per_joint, uncovered = [], []
    statuses, joints, targets = [], [], []
    for out in track_sequence(
        ds,
        model_options=overrides["model"] or None,
        hull_options=overrides["hull"] or None,
        partition_options=overrides["partition"] or None,
        track_options={"method": method, **overrides["track"]},
    ):
        fit = out.fit
        rows["joint"].append(joint_error(fit.state.joints, truth[out.frame]))
        per_joint.append(np.linalg.norm(fit.state.joints - truth[out.frame], axis=1))
        tv, tf, _ = read_mesh(ds.groundtruth_mesh_path(out.frame))
        mean, p95 = surface_error(fit.vertices, tv, tf)
        rows["surf"].append(mean)
        rows["p95"].append(p95)
        if overlap:
            masks = frame_masks(ds, out.frame)
            rows["overlap"].append(
                np.nanmean(overlap_errors(ds.cameras, fit.vertices, faces, masks))
            )
            uncovered.append(uncovered_share(ds.cameras, fit.vertices, faces, masks))
        # The fit and the refinement of its surface (track.refine_iterations): the stage.
        rows["secs"].append(fit.seconds + fit.timings.get("refine", 0.0))
        rows["parts"].append([fit.timings.get(k, 0.0) for k in PARTS])
        rows["iters"].append(fit.iterations)
        statuses.append(fit.status)
        joints.append(fit.state.joints)
        keep = out.targets.get("keep")
        targets.append(int(np.count_nonzero(keep)) if keep is not None else out.hull_points)
    bones = bone_lengths_by_part(np.array(joints))
    per_joint = np.array(per_joint)  # (frames, 15), metres
    sd = {PART_NAMES[p]: float(np.std(v)) for p, v in bones.items()}
    jerr = np.array(rows["joint"])
    names, counts = np.unique(statuses, return_counts=True)
    return {
        "joint": float(jerr.mean()),
        "surf": float(np.mean(rows["surf"])),
        "p95": float(np.mean(rows["p95"])),
        "overlap": float(np.mean(rows["overlap"])) if overlap else float("nan"),
        "bone_sd": max(sd.values()),
        "bone_part": max(sd, key=sd.get),
        "secs": float(np.median(rows["secs"])),
        "secs_mean": float(np.mean(rows["secs"])),
        "parts": np.median(np.array(rows["parts"]), axis=0),
        "iters": float(np.mean(rows["iters"])),
        "drift": float(jerr[-10:].mean() / jerr[:10].mean()) if len(jerr) >= 20 else float("nan"),
        "status": ", ".join(f"{n} {c}" for n, c in zip(names, counts, strict=True)),
        "targets": float(np.median(targets)),
        "joint_series": jerr,
        "extremities": float(per_joint[:, EXTREMITIES].mean()),
        "others": float(per_joint[:, OTHERS].mean()),
        "longest_off": longest_run(per_joint.max(axis=1) > 0.10),
        "uncovered": float(np.mean(uncovered)) if uncovered else float("nan"),
    }


#: Wrists and ankles (the fast ends of the limbs), and the joints other than them and the
#: pelvis (the joint error's 14 without the extremities).
EXTREMITIES = [JOINT_NAMES.index(n) for n in ("wrist_l", "wrist_r", "ankle_l", "ankle_r")]
OTHERS = [j for j in range(1, len(JOINT_NAMES)) if j not in EXTREMITIES]


def longest_run(flags: np.ndarray) -> int:
    """Length of the longest run of True in a 1-D bool array."""
    best = run = 0
    for flag in flags:
        run = run + 1 if flag else 0
        best = max(best, run)
    return best


def uncovered_share(cameras, vertices, faces, masks) -> float:
    """Mean over views of the observed silhouette's share that the fit does not cover, %."""
    shares = []
    for cam, mask in zip(cameras, masks, strict=True):
        if mask is None or not mask.any():
            continue
        rendered = render_silhouette(cam, vertices, faces)
        shares.append(100.0 * np.count_nonzero(mask & ~rendered) / np.count_nonzero(mask))
    return float(np.mean(shares)) if shares else float("nan")


def peak_speed(ds) -> float:
    """The true wrists' and ankles' fastest motion between two frames, cm per frame."""
    _, truth = ds.groundtruth_joints()
    steps = np.linalg.norm(np.diff(truth[:, EXTREMITIES], axis=0), axis=2)
    return 100.0 * float(steps.max())


def fast_table(root: Path, args, methods, overrides) -> None:
    """The fast clips on 8 clean and 4 noisy views (module docstring)."""
    print(
        f"\nFast clips at {args.speed:g}x pace, {args.frames} frames, {args.width}x{args.height}"
        f"; overrides {overrides}"
    )
    print(
        f"{'motion':<14}{'views':<10}{'method':<14}{'peak cm/f':>10}{'wrist+ankle mm':>15}"
        f"{'other mm':>9}{'run >10cm':>10}{'uncovered %':>12}{'overlap %':>10}{'s/frame':>8}"
        f"{'mean s':>8}  status"
    )
    for views, noise, label in ((8, False, "8 clean"), (4, True, "4 noisy")):
        for motion in args.fast_motions.split(","):
            size = (args.width, args.height)
            path = make_dataset(root, motion, args.frames, views, size, noise, args.bvh, args.speed)
            ds = open_dataset(path)
            for method in methods:
                m = evaluate_sequence(ds, method, overrides)
                print(
                    f"{motion:<14}{label:<10}{method:<14}{peak_speed(ds):10.1f}"
                    f"{1000 * m['extremities']:15.1f}{1000 * m['others']:9.1f}"
                    f"{m['longest_off']:10d}{m['uncovered']:12.2f}{m['overlap']:10.2f}"
                    f"{m['secs']:8.3f}{m['secs_mean']:8.3f}  {m['status']}",
                    flush=True,
                )


def row(motion: str, method: str, m: dict) -> str:
    br = m["parts"]
    return (
        f"{motion:<14}{method:<14}{1000 * m['joint']:9.1f}{1000 * m['surf']:8.1f}"
        f"{1000 * m['p95']:8.1f}{m['overlap']:10.2f}{100 * m['bone_sd']:8.2f}{m['secs']:8.3f}"
        f"{br[0]:7.3f}{br[1]:7.3f}{br[2]:7.3f}{br[3]:7.3f}{br[4]:7.3f}{m['iters']:6.1f}"
        f"{m['drift']:6.2f}"
        f"  {m['status']}"
    )


def table(root: Path, args, motions, methods, frames, views, noise, overrides) -> None:
    print(
        f"\n{frames} frames, {views} views, {args.width}x{args.height}"
        f"{', noisy (3 blobs r<=10 px, 3 holes r<=6 px per view)' if noise else ''}"
        f"; overrides {overrides}"
    )
    print(HEADER, flush=True)
    for motion in motions:
        path = make_dataset(root, motion, frames, views, (args.width, args.height), noise, args.bvh)
        ds = open_dataset(path)
        for method in methods:
            print(row(motion, method, evaluate_sequence(ds, method, overrides)), flush=True)


def drift_check(root: Path, args, overrides, frames: int = 100) -> None:
    path = make_dataset(
        root, "jumping_jacks", frames, 8, (args.width, args.height), False, args.bvh
    )
    m = evaluate_sequence(open_dataset(path), "huang2013", overrides, overlap=False)
    j = 1000 * m["joint_series"]
    print(f"\n{frames}-frame drift check (jumping_jacks, 8 views, huang2013)")
    print(f"{'frames':<10}{'joint mm':>9}")
    for lo in range(0, len(j), 10):
        print(f"{lo + 1:>3}-{min(lo + 10, len(j)):<6}{j[lo : lo + 10].mean():9.1f}")
    print(f"last 10 / first 10 = {j[-10:].mean() / j[:10].mean():.2f} (bar: 1.5)", flush=True)


def timed_sequence(ds, overrides: dict, repeat: int) -> dict:
    """Track a dataset (huang2013) and time every frame's track stage ``repeat`` times.

    Other processes share the machine, so each frame keeps its fastest run (same
    inputs, same result): the minimum is the cost of the work itself.
    """
    from perfcap import track as tr
    from perfcap.model import model_from_dataset

    _, truth = ds.groundtruth_joints()
    pm = tr.patch_model(model_from_dataset(ds, **overrides["model"]))
    opts = tr.TrackOptions(**overrides["track"])
    state = None
    secs, parts, iters, targets, jerr = [], [], [], [], []
    for out in track_sequence(
        ds,
        model_options=overrides["model"] or None,
        partition_options=overrides["partition"] or None,
        track_options=overrides["track"],
    ):
        if state is None:
            state = tr.rest_state(pm, ds.model().joints)
        tg = tr.partitioned_targets(out.targets)
        masks = frame_masks(ds, out.frame)
        fields = distance_fields(ds.cameras, masks) if opts.lambda_s > 0 else None
        runs = [tr.track_frame(pm, tg, state, opts, fields) for _ in range(repeat)]
        best = min(runs, key=lambda r: r.seconds)
        secs.append(best.seconds)
        parts.append(
            [best.timings.get(k, 0.0) for k in ("e_step", "silhouette", "assembly", "solve")]
        )
        iters.append(best.iterations)
        targets.append(len(tg))
        jerr.append(joint_error(out.fit.state.joints, truth[out.frame]))
        state = out.fit.state
    return {
        "secs": float(np.median(secs)),
        "parts": np.median(np.array(parts), axis=0),
        "iters": float(np.mean(iters)),
        "targets": float(np.median(targets)),
        "joint": float(np.mean(jerr)),
    }


def sweep(root: Path, args, overrides, key: str, values: list) -> None:
    """Track-stage time against a model or partition parameter."""
    path = make_dataset(
        root,
        args.motions.split(",")[0],
        args.frames,
        args.views,
        (args.width, args.height),
        args.noise,
        args.bvh,
    )
    ds = open_dataset(path)
    section, _, name = key.partition(".")
    print(f"\ntrack-stage time against {key} ({path.name}, huang2013, best of {args.repeat})")
    print(
        f"{key:>26}{'targets':>9}{'s/frame':>9}{'e-step':>8}{'silh':>7}{'assem':>7}{'solve':>7}"
        f"{'iters':>6}{'s/iter':>8}{'joint mm':>9}"
    )
    for value in values:
        o = {s: dict(v) for s, v in overrides.items()}
        o[section][name] = value
        m = timed_sequence(ds, o, args.repeat)
        br = m["parts"]
        print(
            f"{value!s:>26}{m['targets']:9.0f}{m['secs']:9.3f}{br[0]:8.3f}{br[1]:7.3f}"
            f"{br[2]:7.3f}{br[3]:7.3f}{m['iters']:6.1f}{m['secs'] / m['iters']:8.4f}"
            f"{1000 * m['joint']:9.1f}",
            flush=True,
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--motions", default="jumping_jacks,kick,arms_cross,bvh")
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
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    parser.add_argument("--suite", choices=["issue", "fast"], help="run a suite of tables")
    parser.add_argument("--speed", type=float, default=1.5, help="pace of the fast clips")
    parser.add_argument(
        "--fast-motions",
        default="boxing,kick,jumping_jacks",
        help="clips of --suite fast (boxing punches at 12-16 cm per frame at 1x)",
    )
    parser.add_argument("--sweep-patches", help="comma-separated model.n_patches values")
    parser.add_argument("--sweep-targets", help="comma-separated partition.keep_fraction values")
    parser.add_argument("--repeat", type=int, default=3, help="timed runs per frame in sweeps")
    args = parser.parse_args()
    overrides: dict[str, dict] = {"track": {}, "partition": {}, "hull": {}, "model": {}}
    for item in args.set:
        key, _, value = item.partition("=")
        section, _, name = key.partition(".")
        overrides[section][name] = yaml.safe_load(value)
    root = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="bench_track_"))
    root.mkdir(parents=True, exist_ok=True)
    motions, methods = args.motions.split(","), args.methods.split(",")
    start = time.perf_counter()
    if args.sweep_patches or args.sweep_targets:
        if args.sweep_patches:
            values = [int(v) for v in args.sweep_patches.split(",")]
            sweep(root, args, overrides, "model.n_patches", values)
        if args.sweep_targets:
            values = [float(v) for v in args.sweep_targets.split(",")]
            sweep(root, args, overrides, "partition.keep_fraction", values)
    elif args.suite == "fast":
        fast_table(root, args, methods, overrides)
    elif args.suite == "issue":
        table(root, args, motions, methods, args.frames, 8, False, overrides)
        table(root, args, motions, methods, args.frames, 4, True, overrides)
        drift_check(root, args, overrides)
    else:
        table(root, args, motions, methods, args.frames, args.views, args.noise, overrides)
    print(f"\n({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
