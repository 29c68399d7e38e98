"""Speed and agreement of the silhouettes stage (``perfcap.segment``) on real video.

Data: ``../shared/data/utrecht_4cam`` (4 cameras, 644x486, 50 fps, a person on a chair,
an empty-room plate, a millimetre checkerboard calibration), every ``--step``-th frame;
and the built-in body filmed by 6 cameras at 480x360 over a textured room with its shadow
(:mod:`perfcap.synth_video`), where the true masks are known.

Tables:

1. time: learning the plate (per camera, once per dataset), then per frame and view:
   reading the frame, classifying and cleaning it, the agreement step (its share per
   view), and the total; the process's peak resident memory;
2. agreement on the real video, with and without the agreement step: the hull carved from
   a frame's silhouettes (1 cm voxels), projected back, covers this share of each view's
   silhouette and lies this share inside it (min and mean over frames); and the count of
   foreground blobs away from the person (mean per frame);
3. IoU against the true masks on the synthetic sequence, with and without the step.

Usage: ``python benchmarks/bench_silhouettes.py [--step 10] [--quick]``
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

UTRECHT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "utrecht_4cam"


def segment_frames(dataset, params: dict, frames: list[int]) -> dict:
    """Segment ``frames`` with and without the agreement step, timing each part."""
    from perfcap.segment import hull_agreement, learn_background, segment_views, stray_blobs

    cameras = dataset.cameras
    start = time.perf_counter()
    models = [
        learn_background(
            dataset.plate(c.name).frames(limit=params["plate_frames"]),
            params["noise_floor"],
            params["jitter_px"],
        )
        for c in cameras
    ]
    learn = (time.perf_counter() - start) / len(cameras)
    times = {"read": [], "classify": [], "agree": []}
    out = {"raw": [], "agreed": []}
    alone = {**params, "consistency": False}
    for frame in frames:
        t0 = time.perf_counter()
        images = [dataset.image(c.name, frame) for c in cameras]
        t1 = time.perf_counter()
        masks, _ = segment_views(cameras, images, models, alone)
        t2 = time.perf_counter()
        agreed, _ = segment_views(cameras, images, models, params)
        t3 = time.perf_counter()
        times["read"].append((t1 - t0) / len(cameras))
        times["classify"].append((t2 - t1) / len(cameras))
        # The agreement step's own share: its run less the classification it repeats.
        times["agree"].append((t3 - t2 - (t2 - t1)) / len(cameras))
        for key, value in (("raw", masks), ("agreed", agreed)):
            coverage, inside = hull_agreement(cameras, value)
            out[key].append((coverage, inside, [stray_blobs(m) for m in value], value))
    return {"learn": learn, "times": times, **out}


def agreement_table(names: list[str], result: dict) -> None:
    print("\nAgreement: the hull of each frame's silhouettes projected back (1 cm voxels)")
    header = (
        f"{'view':<8} {'step':<8} {'covers min':>10} {'mean':>7} {'inside min':>10} {'mean':>7}"
    )
    print(header + f" {'stray blobs':>11}")
    for i, name in enumerate(names):
        for key, label in (("raw", "off"), ("agreed", "on")):
            cov = np.array([r[0][i] for r in result[key]])
            ins = np.array([r[1][i] for r in result[key]])
            blobs = np.array([r[2][i] for r in result[key]])
            print(
                f"{name:<8} {label:<8} {100 * cov.min():9.1f}% {100 * cov.mean():6.1f}% "
                f"{100 * ins.min():9.1f}% {100 * ins.mean():6.1f}% {blobs.mean():11.2f}"
            )


def time_table(what: str, result: dict, views: int, shape: tuple[int, int]) -> None:
    t = {k: np.median(v) for k, v in result["times"].items()}
    total = sum(t.values())
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\nTime ({what}: {views} views at {shape[1]}x{shape[0]}, median over frames)")
    print(f"  learn plate   {result['learn']:.3f} s per camera (once per dataset)")
    print(f"  read frame    {t['read']:.4f} s per view")
    print(f"  classify+clean {t['classify']:.4f} s per view")
    print(f"  agreement     {t['agree']:.4f} s per view")
    print(f"  total         {total:.4f} s per view ({total * views:.3f} s per frame)")
    print(f"  peak RSS      {rss:.0f} MB")


def synthetic(params: dict, frames: int) -> None:
    from perfcap.config import deep_merge, section_defaults
    from perfcap.dataset import open_dataset
    from perfcap.synth import write_synthetic_dataset
    from perfcap.synth_video import write_video_dataset

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        synth = {"frames": frames, "cameras": 6, "width": 480, "height": 360, "seed": 0}
        write_synthetic_dataset(root / "native", deep_merge(section_defaults("synth"), synth))
        write_video_dataset(root / "native", root / "video", plate_frames=10)
        truth = open_dataset(root / "native")
        video = open_dataset(root / "video", "video")
        result = segment_frames(video, params, truth.frames)
        rows = []
        for i, camera in enumerate(truth.cameras):
            row = [camera.name]
            for key in ("raw", "agreed"):
                ious = []
                for frame, entry in zip(truth.frames, result[key], strict=True):
                    true = truth.silhouette(camera.name, frame)
                    found = entry[3][i]
                    ious.append(np.count_nonzero(true & found) / np.count_nonzero(true | found))
                row += [min(ious), float(np.mean(ious))]
            rows.append(row)
    time_table("synthetic", result, len(video.cameras), (360, 480))
    print("\nIoU against the true masks (synthetic, textured room, shadow, noise)")
    print(f"{'view':<8} {'off min':>8} {'off mean':>9} {'on min':>8} {'on mean':>8}")
    for name, *row in rows:
        print(f"{name:<8} {row[0]:8.3f} {row[1]:9.3f} {row[2]:8.3f} {row[3]:8.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--step", type=int, default=10, help="every step-th Utrecht frame")
    parser.add_argument("--quick", action="store_true", help="5 frames of each")
    args = parser.parse_args()
    from perfcap.config import section_defaults
    from perfcap.dataset import open_dataset

    params = section_defaults("silhouettes")
    synthetic(params, 2 if args.quick else 6)
    if not UTRECHT.is_dir():
        print(f"\n{UTRECHT} not found: the real-video tables are skipped")
        return
    dataset = open_dataset(UTRECHT, "video", video={"units": "mm"})
    frames = dataset.frames[:: args.step][: 5 if args.quick else None]
    result = segment_frames(dataset, params, frames)
    camera = dataset.cameras[0]
    time_table(f"Utrecht, {len(frames)} frames", result, 4, (camera.height, camera.width))
    agreement_table([c.name for c in dataset.cameras], result)


if __name__ == "__main__":
    main()
