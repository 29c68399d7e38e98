"""The ``perfcap`` command: run any single stage by hand with the workflow's code.

User errors (:class:`perfcap.errors.InputError`) print one line and exit with
status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from perfcap.errors import InputError

MAX_ERRORS_SHOWN = 20


def _add_dataset_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", help="dataset folder")
    parser.add_argument(
        "--format", default="native", choices=("native", "vlasic", "video"), help="dataset layout"
    )
    parser.add_argument(
        "--frames", nargs=2, type=int, metavar=("FIRST", "LAST"), help="inclusive frame range"
    )
    parser.add_argument("--up", help="up axis of a vlasic dataset (default +y)")
    parser.add_argument(
        "--missing-views",
        choices=("error", "skip"),
        help="a missing or unreadable silhouette is an error or a skipped view (default: "
        "the dataset's own policy, error unless its dataset.json says skip)",
    )
    parser.add_argument(
        "--fps", type=float, help="frame rate of a vlasic (default 30) or video dataset"
    )
    video = parser.add_argument_group("video datasets (--format video)")
    video.add_argument("--units", choices=("m", "cm", "mm"), help="calibration units (default m)")
    video.add_argument("--take", help="take pattern (default {camera}/video)")
    video.add_argument("--plate", help="background plate pattern (default {camera}/background)")
    video.add_argument("--calibration", help="calibration file pattern, e.g. {camera}/config.xml")
    video.add_argument(
        "--offset",
        action="append",
        metavar="CAMERA=N",
        help="frames to skip at the start of a camera's take; repeatable",
    )
    video.add_argument("--silhouettes", help="silhouettes folder (default: <results>/silhouettes)")


def _open(args: argparse.Namespace):
    from perfcap.stages import open_spec

    return open_spec(_spec(args), holdout=True)


def cmd_check(args: argparse.Namespace) -> int:
    from perfcap.check import check_dataset, format_summary

    dataset = _open(args)
    report = check_dataset(
        dataset, require_model=args.require_model, allow_missing=args.allow_missing
    )
    print(format_summary(dataset, report))
    for line in report.errors[:MAX_ERRORS_SHOWN]:
        print(f"error: {line}", file=sys.stderr)
    if len(report.errors) > MAX_ERRORS_SHOWN:
        print(f"error: ... and {len(report.errors) - MAX_ERRORS_SHOWN} more", file=sys.stderr)
    return 0 if report.ok else 2


def cmd_cameras(args: argparse.Namespace) -> int:
    import numpy as np

    from perfcap.dataset import write_cameras

    dataset = _open(args)
    if args.json:
        write_cameras(args.json, dataset.cameras)
        print(f"wrote {len(dataset.cameras)} cameras to {args.json}")
        return 0
    header = f"{'name':<12} {'size':>9} {'fx':>8} {'fy':>8} {'cx':>7} {'cy':>7}  centre (m)"
    print(header + "              view direction")
    for cam in dataset.cameras:
        c = cam.centre
        view = cam.R[2]  # the optical axis in world coordinates
        print(
            f"{cam.name:<12} {cam.width:>4}x{cam.height:<4} {cam.K[0, 0]:8.1f} {cam.K[1, 1]:8.1f} "
            f"{cam.K[0, 2]:7.1f} {cam.K[1, 2]:7.1f}  ({c[0]:+.3f}, {c[1]:+.3f}, {c[2]:+.3f})"
            f"  ({view[0]:+.2f}, {view[1]:+.2f}, {view[2]:+.2f})"
            + ("  dist " + np.array2string(cam.dist, precision=4) if cam.has_distortion else "")
        )
    return 0


SYNTH_FLAGS = (
    ("motion", str),
    ("frames", int),
    ("fps", float),
    ("speed", float),
    ("build", str),
    ("rig", str),
    ("cameras", int),
    ("radius", float),
    ("width", int),
    ("height", int),
    ("seed", int),
    ("bvh", str),
    ("bvh_start", int),
)


def cmd_synth(args: argparse.Namespace) -> int:
    from perfcap.logs import configure
    from perfcap.synth import write_synthetic_dataset

    flags = [f"{key}={getattr(args, key)}" for key, _ in SYNTH_FLAGS if getattr(args, key)]
    params = _stage_params("synth", flags + (args.set or []))
    configure()
    write_synthetic_dataset(args.out, params, name=args.name)
    return 0


def _stage_params(section: str, assignments: list[str] | None) -> dict:
    """Schema defaults of a section with ``--set key=value`` changes, validated."""
    from perfcap.config import deep_merge, section_defaults, set_dotted, validate_section

    params = section_defaults(section)
    for assignment in assignments or []:
        update: dict = {}
        set_dotted(update, assignment)
        params = deep_merge(params, update)
    validate_section(params, section)
    return params


def _spec(args: argparse.Namespace) -> dict:
    spec = {"path": args.dataset, "format": args.format, "frames": args.frames}
    spec = {**spec, "up": args.up, "fps": args.fps, "missing_views": args.missing_views}
    if args.format == "video":
        spec["video"] = _video_spec(args)
    return spec


def _video_spec(args: argparse.Namespace) -> dict:
    """A video dataset's layout from the command line."""
    offsets = {}
    for item in args.offset or []:
        camera, sep, value = item.partition("=")
        if not sep or not value.strip().isdigit():
            raise InputError(f"--offset {item!r}: expected CAMERA=N with N >= 0")
        offsets[camera] = int(value)
    results = Path(args.results) if getattr(args, "results", None) else None
    if results is None:
        results = Path("results") / Path(args.dataset).name
    return {
        "take": args.take,
        "plate": args.plate,
        "calibration": args.calibration,
        "units": args.units,
        "frame_offsets": offsets,
        "silhouettes": args.silhouettes or str(results / "silhouettes"),
    }


def _results(args: argparse.Namespace) -> Path:
    """The results folder of by-hand runs: ``--results`` or ``results/<dataset folder>``."""
    return Path(args.results) if args.results else Path("results") / Path(args.dataset).name


def _frame_file(folder: Path, frame: int, suffix: str) -> Path:
    from perfcap.dataset import frame_name

    return folder / f"{frame_name(frame)}{suffix}"


def _previous_frames(args: argparse.Namespace) -> list[int]:
    """Frames before ``args.frame`` in the dataset, nearest first."""
    from perfcap.dataset import list_frames

    frames = list_frames(args.dataset, args.format)
    if args.frame not in frames:
        raise InputError(f"{args.dataset}: frame {args.frame} is not in the dataset")
    return frames[: frames.index(args.frame)][::-1]


def cmd_model(args: argparse.Namespace) -> int:
    from perfcap.logs import configure
    from perfcap.stages import run_model

    configure()
    out = Path(args.out) if args.out else _results(args) / "model.npz"
    run_model(_spec(args), _stage_params("model", args.set), out)
    print(f"wrote {out}")
    return 0


def cmd_silhouettes(args: argparse.Namespace) -> int:
    from perfcap.logs import configure
    from perfcap.stages import run_background, run_silhouettes

    configure()
    if args.format != "video":
        raise InputError(
            f"{args.dataset}: silhouettes are made for video datasets (--format video)"
        )
    params = _stage_params("silhouettes", args.set)
    spec = _spec(args)
    folder = Path(spec["video"]["silhouettes"])
    background = folder.parent / "background.npz"
    if not background.is_file():
        run_background(spec, params, background)
        print(f"wrote {background}")
    record = _frame_file(folder, args.frame, ".json")
    run_silhouettes(spec, args.frame, params, background, record)
    print(f"wrote {folder}/<camera>/{record.stem}.png and {record}")
    return 0


def cmd_hull(args: argparse.Namespace) -> int:
    from perfcap.logs import configure
    from perfcap.stages import run_hull

    configure()
    out = Path(args.out) if args.out else _frame_file(_results(args) / "hull", args.frame, ".ply")
    run_hull(_spec(args), args.frame, _stage_params("hull", args.set), out)
    print(f"wrote {out}")
    return 0


def cmd_partition(args: argparse.Namespace) -> int:
    from perfcap.logs import configure
    from perfcap.stages import run_partition

    configure()
    res = _results(args)
    before = _previous_frames(args)
    if not before:
        raise InputError(f"frame {args.frame} is the first frame: its fit is the model")
    fits = [_frame_file(res / "fit", f, ".npz") for f in before[:2]]
    out = Path(args.out) if args.out else _frame_file(res / "targets", args.frame, ".npz")
    run_partition(
        _frame_file(res / "hull", args.frame, ".ply"),
        res / "model.npz",
        fits[0],
        fits[1] if len(fits) > 1 else None,
        args.frame,
        _stage_params("partition", args.set),
        out,
    )
    print(f"wrote {out}")
    return 0


def cmd_track(args: argparse.Namespace) -> int:
    from perfcap.logs import configure
    from perfcap.stages import run_track

    configure()
    params = _stage_params("track", args.set)  # a bad setting needs no dataset to report
    res = _results(args)
    before = _previous_frames(args)
    out = _frame_file(res / "fit", args.frame, ".npz")
    status = run_track(
        res / "model.npz",
        args.frame,
        params,
        out,
        out.with_suffix(".ply"),
        previous=_frame_file(res / "fit", before[0], ".npz") if before else None,
        targets=_frame_file(res / "targets", args.frame, ".npz"),
        hull=_frame_file(res / "hull", args.frame, ".ply"),
        before_previous=_frame_file(res / "fit", before[1], ".npz") if len(before) > 1 else None,
        dataset=_spec(args),
        register=_stage_params("register", None),
    )
    print(f"wrote {out} ({status})")
    return 0


def cmd_register(args: argparse.Namespace) -> int:
    from perfcap.dataset import frame_name, list_frames
    from perfcap.logs import configure
    from perfcap.register import later_frames
    from perfcap.stages import run_register

    configure()
    params = _stage_params("register", args.set)
    res = _results(args)
    frames = list_frames(args.dataset, args.format)
    if args.frames:
        frames = [f for f in frames if args.frames[0] <= f <= args.frames[1]]
    frame = args.frame if args.frame is not None else params["frame"]
    frame = frames[0] if frame is None else frame
    if frame not in frames:
        raise InputError(f"{args.dataset}: frame {frame} is not in the dataset")
    hull = res / "hull" / f"{frame_name(frame)}.ply"
    if not hull.is_file():
        raise InputError(f"{hull}: missing (run `perfcap hull` for frame {frame} first)")
    first = frames[0]
    first_hull = res / "hull" / f"{frame_name(first)}.ply"
    if frame != first and not first_hull.is_file():
        raise InputError(f"{first_hull}: missing (the model is posed to the first frame)")
    later = later_frames(frames, frame, params["shape_frames"], params["shape_stride"])
    later_hulls = {k: res / "hull" / f"{frame_name(k)}.ply" for k in later}
    for k, path in later_hulls.items():
        if not path.is_file():
            raise InputError(
                f"{path}: missing (frame {k} refines the shape: run `perfcap hull` for it "
                f"first, or set register.shape_frames=1)"
            )
    out = Path(args.out) if args.out else res / "model"
    info = run_register(
        _spec(args),
        frame,
        hull,
        params,
        out,
        figure=res / "plots" / "register.png",
        first_frame=first if frame != first else None,
        first_hull=first_hull if frame != first else None,
        later_hulls=later_hulls,
    )
    print(f"wrote {out} (mean overlap {info['mean_overlap_pct']:.2f}%)")
    return 0


def _add_stage_args(parser: argparse.ArgumentParser, section: str, frame: bool) -> None:
    _add_dataset_args(parser)
    if frame:
        parser.add_argument("--frame", type=int, required=True, help="frame number")
    parser.add_argument(
        "--results", help="results folder of the dataset (default: results/<dataset folder>)"
    )
    parser.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help=f"a {section} parameter (see config/README.md); repeatable",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="perfcap", description="Marker-less performance capture, one stage at a time."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("check", help="validate a dataset and print a summary")
    _add_dataset_args(p)
    p.add_argument("--require-model", action="store_true", help="a missing model is an error")
    p.add_argument(
        "--allow-missing",
        action="store_true",
        help="accept missing or unreadable silhouettes as missing views (--missing-views skip)",
    )
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("cameras", help="print a dataset's cameras or convert them to JSON")
    _add_dataset_args(p)
    p.add_argument("--json", metavar="FILE", help="write the cameras as native cameras.json")
    p.set_defaults(func=cmd_cameras)

    p = sub.add_parser("synth", help="render a synthetic dataset with ground truth")
    p.add_argument("--out", required=True, help="destination dataset folder")
    p.add_argument("--name", default="synthetic", help="dataset name")
    for key, kind in SYNTH_FLAGS:
        p.add_argument("--" + key.replace("_", "-"), dest=key, type=kind, help=f"synth.{key}")
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="any synth key, dotted for nested ones (e.g. noise.blobs=3); repeatable",
    )
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("model", help="prepare the reference model for tracking")
    _add_stage_args(p, "model", frame=False)
    p.add_argument("--out", help="model file (default: <results>/model.npz)")
    p.set_defaults(func=cmd_model)

    p = sub.add_parser(
        "silhouettes", help="segment one frame of a video dataset (learns the plates first)"
    )
    _add_stage_args(p, "silhouettes", frame=True)
    p.set_defaults(func=cmd_silhouettes)

    p = sub.add_parser("hull", help="carve one frame's visual hull")
    _add_stage_args(p, "hull", frame=True)
    p.add_argument("--out", help="hull PLY (default: <results>/hull/<frame>.ply)")
    p.set_defaults(func=cmd_hull)

    p = sub.add_parser("register", help="fit the built-in body to one frame (no model needed)")
    _add_stage_args(p, "register", frame=False)
    p.add_argument(
        "--frame", type=int, help="frame to register (default: register.frame, else the first)"
    )
    p.add_argument("--out", help="model folder (default: <results>/model)")
    p.set_defaults(func=cmd_register)

    p = sub.add_parser("partition", help="sort one frame's hull points into body parts")
    _add_stage_args(p, "partition", frame=True)
    p.add_argument("--out", help="targets file (default: <results>/targets/<frame>.npz)")
    p.set_defaults(func=cmd_partition)

    p = sub.add_parser("track", help="fit one frame from the previous frame's fit")
    _add_stage_args(p, "track", frame=True)
    p.set_defaults(func=cmd_track)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``perfcap`` console command."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except InputError as exc:
        print(f"perfcap: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
