"""The ``perfcap`` command: run any single stage by hand with the workflow's code.

User errors (:class:`perfcap.errors.InputError`) print one line and exit with
status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from perfcap.errors import InputError

MAX_ERRORS_SHOWN = 20


def _add_dataset_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", help="dataset folder")
    parser.add_argument(
        "--format", default="native", choices=("native", "vlasic"), help="dataset layout"
    )
    parser.add_argument(
        "--frames", nargs=2, type=int, metavar=("FIRST", "LAST"), help="inclusive frame range"
    )


def _open(args: argparse.Namespace):
    from perfcap.dataset import open_dataset

    frames = tuple(args.frames) if args.frames else None
    return open_dataset(args.dataset, format=args.format, frames=frames)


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
    from perfcap.config import deep_merge, section_defaults, set_dotted, validate_section
    from perfcap.logs import configure
    from perfcap.synth import write_synthetic_dataset

    params = section_defaults("synth")
    for key, _ in SYNTH_FLAGS:
        value = getattr(args, key)
        if value is not None:
            params[key] = value
    for assignment in args.set or []:
        update: dict = {}
        set_dotted(update, assignment)
        params = deep_merge(params, update)
    validate_section(params, "synth")
    configure()
    write_synthetic_dataset(args.out, params, name=args.name)
    return 0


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
        help="accept absent silhouettes as missing views instead of errors",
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
