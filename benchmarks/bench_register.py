"""First-frame registration: accuracy and time on synthetic first frames, tracking from the
registered model against the true one, and the real crane through the workflow.

Usage::

    python benchmarks/bench_register.py [--workdir DIR] [--frames 30] [--size 640x480]
        [--motions walk,jumping_jacks,...] [--bodies 2] [--no-track] [--no-crane]
        [--crane PATH] [--decompose] [--set KEY=VALUE ...]

Tables:

1. One row per (motion, rig, body): ``--bodies`` built-in bodies with shape parameters
   drawn away from the three builds (seeded per motion and body: gender, muscle, weight,
   stature 1.5-2.0 m, length scales 0.92-1.08; body 0 is the one earlier notes quote),
   each with its first frame taken mid-clip, on 8 clean ring views and on 4
   noisy HumanEva-like views (3 blobs r<=10 px and 3 holes r<=6 px per view). Frame-0
   joint error (mm, 14 joints), surface error (mm, fitted vertices to the true surface),
   mean silhouette overlap error (%), stature (fitted / true) and seconds; per rig, the
   mean, the worst and how many rows are under the issue's 30 mm.
2. The same sequences tracked for ``--frames`` frames from the registered model and from
   the true model (``perfcap.pipeline.track_sequence``): mean joint error over the
   tracked frames and their ratio (bar: 1.5).
3. With ``--decompose``: the same tracking from the registered model with parts of it
   replaced by the truth (its frame-0 surface before the refinement toward the
   silhouettes; the true shape in the registered pose; the registered shape in the true
   pose), to tell which part of the registration the gap of table 2 comes from.
4. The real crane (``../shared/data/vlasic_crane``, frames 0-19, P matrices and
   silhouettes only) through ``snakemake --cores 2``: register -> track -> evaluate;
   mean overlap over the 8 views (bar 4 %), then again with ``Camera1`` held out: the
   overlap of the 7 fitted views and of the held-out one (bar 8 %); wall times.

Datasets are rendered into ``--workdir`` once and reused. ``--set`` changes a key of the
config's ``register`` section (``--set refine_frames=true``; repeatable) for every
registration, the crane's included; the registered models then go to folders named
after the changes, beside the defaults'.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
CRANE = REPO.parent / "shared" / "data" / "vlasic_crane"

#: First frames mid-clip: (motion, first frame of the clip).
MOTIONS = {
    "walk": 12,
    "jumping_jacks": 20,
    "squat": 45,
    "kick": 25,
    "bend": 68,
    "spin": 30,
    "arms_cross": 45,
}

RIGS = {"8 clean": (8, False), "4 noisy": (4, True)}


def shape_for(motion: str, body: int = 0) -> dict:
    """Shape parameters away from the three builds, seeded by the motion's name and the
    body's number."""
    rng = np.random.default_rng([sum(map(ord, motion)), 12 + body])
    shape = {
        "gender": float(rng.uniform(0.0, 1.0)),
        "muscle": float(rng.uniform(0.2, 0.8)),
        "weight": float(rng.uniform(0.2, 0.9)),
        "stature": float(rng.uniform(1.5, 2.0)),
    }
    for name in ("torso", "upper_arm", "forearm", "thigh", "shin", "shoulders"):
        shape[name] = float(rng.uniform(0.92, 1.08))
    return shape


def make(root: Path, motion: str, rig: str, frames: int, size, body: int = 0) -> Path:
    """The cached synthetic dataset of a (motion, rig, body), with its true model."""
    from perfcap.config import section_defaults
    from perfcap.synth import write_synthetic_dataset

    views, noisy = RIGS[rig]
    suffix = f"_body{body}" if body else ""
    out = root / (
        f"{motion}_{views}v{'_noisy' if noisy else ''}_{size[0]}x{size[1]}_{frames}f{suffix}"
    )
    if (out / "dataset.json").exists():
        return out
    p = section_defaults("synth")
    p.update(
        motion=motion,
        start=MOTIONS[motion],
        frames=frames,
        width=size[0],
        height=size[1],
        shape=shape_for(motion, body),
    )
    if views == 4:
        p["rig"] = "humaneva"
    else:
        p["cameras"] = views
    if noisy:
        p["noise"].update(blobs=3, blob_radius_px=10.0, holes=3, hole_radius_px=6.0)
    write_synthetic_dataset(out, p, name=out.name)
    return out


def register_dataset(path: Path, out: Path, changes: dict | None = None) -> dict:
    """Register frame 0 of a dataset into ``out`` (a model folder), with ``changes`` to
    the config's ``register`` section; the figures."""
    from perfcap.config import section_defaults, validate_section
    from perfcap.dataset import open_dataset
    from perfcap.evaluate import joint_error, surface_error
    from perfcap.hull import carve_hull, write_hull
    from perfcap.io import read_mesh
    from perfcap.register import later_frames
    from perfcap.stages import frame_masks, run_register

    ds = open_dataset(path)
    params = {**section_defaults("register"), **(changes or {})}
    validate_section(params, "register")
    hulls = {}
    frames = ds.frames
    for k in [0, *later_frames(frames, 0, params["shape_frames"], params["shape_stride"])]:
        hulls[k] = out.parent / "hull" / f"{k}.ply"
        if not hulls[k].is_file():
            hulls[k].parent.mkdir(parents=True, exist_ok=True)
            write_hull(hulls[k], carve_hull(ds.cameras, frame_masks(ds, k), frame=k))
    spec = {"path": str(path), "format": "native"}
    start = time.perf_counter()
    info = run_register(spec, 0, hulls.pop(0), params, out, later_hulls=hulls)
    seconds = time.perf_counter() - start
    from perfcap.dataset import read_model

    reg = read_model(out)
    truth = ds.groundtruth_joints()[1][0]
    tv, tf, _ = read_mesh(ds.groundtruth_mesh_path(0))
    return {
        "joint": 1000 * joint_error(reg.joints, truth),
        "surface": 1000 * surface_error(reg.vertices, tv, tf)[0],
        "overlap": info["mean_overlap_pct"],
        "stature": info["shape"]["stature"],
        "true_stature": ds.meta["synthetic"]["body"]["shape"]["stature"],
        "seconds": seconds,
    }


def tracked_error(path: Path, model_dir: Path | None) -> float:
    """Mean joint error (mm) over the tracked frames (not the first)."""
    from perfcap.dataset import open_dataset
    from perfcap.evaluate import joint_error
    from perfcap.pipeline import track_sequence

    ds = open_dataset(path)
    truth = ds.groundtruth_joints()[1]
    errors = [
        1000 * joint_error(out.fit.state.joints, truth[out.frame])
        for out in track_sequence(ds, model_dir=model_dir)
    ]
    return float(np.mean(errors))


def decomposed_models(path: Path, out: Path, motion: str, body: int) -> dict[str, Path]:
    """The registered model taken apart: model folders of its frame-0 surface before the
    refinement, the true shape in the registered pose, the registered shape in the true
    pose (the last three unrefined), written beside ``out``."""
    from perfcap.articulated import ArticulatedState
    from perfcap.config import section_defaults
    from perfcap.dataset import write_model
    from perfcap.register.subject import pose, shape_subject
    from perfcap.shape import Shape
    from perfcap.synth import make_sequence

    info = json.loads((out / "register.json").read_text())
    saved = np.load(out / "subject.npz")
    registered = ArticulatedState(
        saved["local_rotations"].astype(np.float64), saved["root_translation"].astype(np.float64)
    )
    p = section_defaults("synth")
    p.update(frames=1, motion=motion, start=MOTIONS[motion], shape=shape_for(motion, body))
    seq = make_sequence(p)
    true = seq.state(0)
    fitted = shape_subject(Shape.from_dict(info["shape"]))
    truth = shape_subject(Shape.from_dict(shape_for(motion, body)))
    np.testing.assert_allclose(pose(truth, true)[1], seq.joints[0], atol=1e-6)  # the same body
    models = {}
    for name, subject, state in (
        ("unrefined", fitted, registered),
        ("true shape", truth, registered),
        ("true pose", fitted, true),
    ):
        models[name] = out.parent / "decomposed" / name.replace(" ", "_")
        vertices, joints = pose(subject, state)
        write_model(models[name], vertices, subject.faces, joints, subject.weights)
    return models


def run_crane(root: Path, crane: Path, holdout: list[str], changes: dict | None = None) -> dict:
    """The crane through ``snakemake --cores 2`` (optionally with held-out views and
    changes to the ``register`` section)."""
    name = ("crane_holdout" if holdout else "crane") + changes_tag(changes)
    work = root / name
    work.mkdir(parents=True, exist_ok=True)
    config = {"datasets": {"crane": {"path": str(crane), "format": "vlasic"}}}
    overrides = {}
    if holdout:
        overrides["evaluate"] = {"holdout_views": holdout}
    if changes:
        overrides["register"] = dict(changes)
    if overrides:
        config["datasets"]["crane"]["overrides"] = overrides
    (work / "config.yaml").write_text(yaml.safe_dump(config))
    start = time.perf_counter()
    subprocess.run(
        [
            sys.executable,
            "-m",
            "snakemake",
            "--cores",
            "2",
            "-q",
            "-s",
            str(REPO / "workflow" / "Snakefile"),
            "--directory",
            str(work),
            "--configfile",
            str(work / "config.yaml"),
            "--replace-workflow-config",
        ],
        check=True,
        stdout=subprocess.DEVNULL,
    )
    wall = time.perf_counter() - start
    summary = json.loads((work / "results" / "crane" / "eval" / "summary.json").read_text())
    register = json.loads((work / "results" / "crane" / "model" / "register.json").read_text())
    metrics = summary["metrics"]
    out = {
        "wall": wall,
        "overlap": metrics["overlap_pct"]["mean"],
        "overlap_max": metrics["overlap_pct"]["max"],
        "register_s": sum(register["seconds"].values()),
        "register_overlap": register["mean_overlap_pct"],
        "stature": register["shape"]["stature"],
        "status": summary["status"],
    }
    if holdout:
        out["holdout"] = metrics["holdout_overlap"]["mean"]
    return out


def changes_tag(changes: dict | None) -> str:
    """Folder suffix naming the ``--set`` changes (empty without them)."""
    return "".join(f"_{k}={v}" for k, v in sorted((changes or {}).items()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/bench_register"))
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--motions", default=",".join(MOTIONS))
    parser.add_argument("--rigs", default=",".join(RIGS))
    parser.add_argument("--bodies", type=int, default=2, help="bodies per (motion, rig)")
    parser.add_argument("--no-track", action="store_true")
    parser.add_argument("--no-crane", action="store_true")
    parser.add_argument(
        "--decompose",
        action="store_true",
        help="also track from the registered model with parts of it replaced by the truth",
    )
    parser.add_argument("--crane", type=Path, default=CRANE)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a change to the config's register section (repeatable)",
    )
    args = parser.parse_args()
    from perfcap.config import set_dotted

    changes: dict = {}
    for assignment in args.set:
        set_dotted(changes, assignment)
    tag = changes_tag(changes)
    size = tuple(int(x) for x in args.size.split("x"))
    args.workdir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()

    print(f"Registration of frame 0, {size[0]}x{size[1]}, shapes away from the builds")
    print(
        f"{'motion':<14}{'rig':<9}{'body':>5}{'joint mm':>9}{'surf mm':>8}{'overlap %':>10}"
        f"{'stature':>14}{'seconds':>8}"
    )
    rows = []
    failed = {rig: 0 for rig in args.rigs.split(",")}
    for rig in args.rigs.split(","):
        for motion in args.motions.split(","):
            for body in range(args.bodies):
                path = make(args.workdir, motion, rig, args.frames, size, body)
                out = path.parent / f"{path.name}_registered{tag}" / "model"
                try:
                    r = register_dataset(path, out, changes)
                except Exception as exc:  # a failed registration is a row, not the end
                    print(f"{motion:<14}{rig:<9}{body:5d}  failed: {exc}")
                    failed[rig] += 1
                    continue
                rows.append((motion, rig, body, path, out, r))
                print(
                    f"{motion:<14}{rig:<9}{body:5d}{r['joint']:9.1f}{r['surface']:8.1f}"
                    f"{r['overlap']:10.2f}{r['stature']:7.3f}/{r['true_stature']:.3f}"
                    f"{r['seconds']:8.1f}"
                )
    for rig in args.rigs.split(","):
        sel = [r for _, g, _, _, _, r in rows if g == rig]
        if sel:
            joints = [r["joint"] for r in sel]
            print(
                f"{'mean':<14}{rig:<9}{'':>5}{np.mean(joints):9.1f}"
                f"{np.mean([r['surface'] for r in sel]):8.1f}"
                f"{np.mean([r['overlap'] for r in sel]):10.2f}{'':>14}"
                f"{np.mean([r['seconds'] for r in sel]):8.1f}"
            )
            print(
                f"{'worst':<14}{rig:<9}{'':>5}{np.max(joints):9.1f}   "
                f"{sum(j < 30.0 for j in joints)} of {len(sel) + failed[rig]} under 30 mm"
            )

    tracked: dict[Path, float] = {}  # mean joint error by model folder or dataset
    if not args.no_track:
        print(f"\nTracking {args.frames} frames from the registered model vs the true model")
        print(f"{'motion':<14}{'rig':<9}{'body':>5}{'registered':>11}{'true':>8}{'ratio':>7}")
        for motion, rig, body, path, out, _ in rows:
            registered = tracked[out] = tracked_error(path, out)
            true = tracked[path] = tracked_error(path, None)
            print(
                f"{motion:<14}{rig:<9}{body:5d}{registered:11.1f}{true:8.1f}"
                f"{registered / true:7.2f}"
            )

    if args.decompose:
        print(
            f"\nWhere the tracking gap comes from: {args.frames} frames tracked from the "
            "registered model, its surface unrefined, with the true shape, with the true pose"
        )
        print(
            f"{'motion':<14}{'rig':<9}{'body':>5}{'registered':>11}{'unrefined':>10}"
            f"{'true shape':>11}{'true pose':>10}{'true':>8}"
        )
        for motion, rig, body, path, out, _ in rows:
            models = decomposed_models(path, out, motion, body)
            errors = [
                tracked[out] if out in tracked else tracked_error(path, out),
                *(tracked_error(path, m) for m in models.values()),
                tracked[path] if path in tracked else tracked_error(path, None),
            ]
            print(
                f"{motion:<14}{rig:<9}{body:5d}"
                + "".join(f"{e:{w}.1f}" for e, w in zip(errors, (11, 10, 11, 10, 8), strict=True))
            )

    if not args.no_crane and (args.crane / "calibration").is_dir():
        print("\nThe crane (frames 0-19, 8 views 1600x1200) through snakemake --cores 2")
        plain = run_crane(args.workdir, args.crane, [], changes)
        held = run_crane(args.workdir, args.crane, ["Camera1"], changes)
        print(
            f"all 8 views fitted: mean overlap {plain['overlap']:.2f}% (max frame "
            f"{plain['overlap_max']:.2f}%), registration {plain['register_overlap']:.2f}% "
            f"in {plain['register_s']:.1f} s, stature {plain['stature']:.3f} m, "
            f"statuses {plain['status']}, wall {plain['wall']:.0f} s"
        )
        print(
            f"Camera1 held out: fitted views {held['overlap']:.2f}%, Camera1 "
            f"{held['holdout']:.2f}%, registration {held['register_s']:.1f} s, wall "
            f"{held['wall']:.0f} s"
        )
    print(f"\n({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
