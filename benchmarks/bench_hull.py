"""Speed, memory and density of the visual hull stage (``perfcap.hull.carve_hull``).

Every configuration runs in its own subprocess pinned to one CPU core, with BLAS and
OpenCV limited to one thread, so that times are per frame on one core and the peak
memory is that configuration's alone. The silhouettes are made (rendered or read)
before timing; a warm-up carve loads the lazy imports and marching-cubes tables.

Columns: seconds per frame (median wall time over ``--repeats`` carves, and the CPU
time of the fastest), the share of the three phases (distance transforms, hierarchical
carving, surface evaluation + marching cubes + refinement), the peak of memory traced by
``tracemalloc`` during one carve and the process's peak resident set size, the hull's
vertex count, and its accuracy: the smallest IoU between the hull's reprojection and a
silhouette over the views (synthetic), or the smallest share of the reprojection inside
the silhouette / of the silhouette covered (crane); then the seconds per frame of the
silhouettes' distance fields the tracker reads (``perfcap.silhouette.distance_fields``)
and of those its output surface is refined toward (``consistent_fields``, the hull drawn
from its camera-facing triangles: ``track.consistent_silhouettes``), medians.

Data: the built-in body in a simple pose filmed by a ring of 4, 8 or 16 cameras at
1024x768 and 1600x1200, and the Vlasic crane (8 views, 1600x1200, frame 0) when
``../shared/data/vlasic_crane`` is present.

Usage: ``python benchmarks/bench_hull.py [--repeats 5] [--quick]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

CRANE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "vlasic_crane"
VOXELS = (0.02, 0.01, 0.005)
SIZES = ((1024, 768), (1600, 1200))
VIEWS = (4, 8, 16)
ONE_THREAD = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
}


def synthetic_scene(views: int, width: int, height: int):
    """Cameras and silhouettes of the posed built-in body."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    from perfcap.body import load_body, pose_body
    from perfcap.render import render_silhouette
    from perfcap.skeleton import JOINT_NAMES
    from perfcap.synth import make_rig

    body = load_body("average", "full")
    local = np.tile(np.eye(3), (15, 1, 1))
    for joint, (axis, degrees) in {
        "shoulder_l": ("y", -50),
        "elbow_r": ("x", -60),
        "knee_l": ("x", 40),
    }.items():
        local[JOINT_NAMES.index(joint)] = Rotation.from_euler(axis, degrees, True).as_matrix()
    vertices, _ = pose_body(body, local, np.zeros(3))
    cameras = make_rig("ring", views, 3.5, [1.0, 2.2], width, height, vertices)
    masks = [render_silhouette(c, vertices, body.faces) for c in cameras]
    return cameras, masks


def crane_scene(frame: int):
    """Cameras and silhouettes of one frame of the crane sequence."""
    from perfcap.dataset import VlasicDataset

    dataset = VlasicDataset(CRANE)
    return dataset.cameras, [dataset.silhouette(c.name, frame) for c in dataset.cameras]


def accuracy(cameras, masks, hull, data: str) -> str:
    """Reprojection agreement of a hull with the silhouettes, as a short string."""
    import numpy as np

    from perfcap.render import render_silhouette

    ious, inside, covered = [], [], []
    for camera, mask in zip(cameras, masks, strict=True):
        rendered = render_silhouette(camera, hull.vertices, hull.faces)
        common = np.count_nonzero(rendered & mask)
        ious.append(common / max(np.count_nonzero(rendered | mask), 1))
        inside.append(common / max(np.count_nonzero(rendered), 1))
        covered.append(common / max(np.count_nonzero(mask), 1))
    if data == "crane":
        return f"in {min(inside):.4f} cov {min(covered):.4f}"
    return f"IoU {min(ious):.4f}"


def worker(config: dict) -> dict:
    """Measure one configuration (runs in the subprocess)."""
    import resource
    import time
    import tracemalloc

    import cv2
    import numpy as np

    from perfcap.hull import carve_hull
    from perfcap.silhouette import consistent_fields, distance_fields

    cv2.setNumThreads(1)
    if config["data"] == "crane":
        cameras, masks = crane_scene(config["frame"])
    else:
        cameras, masks = synthetic_scene(config["views"], config["width"], config["height"])
    voxel = config["voxel"]
    carve_hull(cameras, masks, voxel_size=0.02)  # warm-up: imports, tables
    walls, cpus, hull = [], [], None
    for _ in range(config["repeats"]):
        wall, cpu = time.perf_counter(), time.process_time()
        hull = carve_hull(cameras, masks, voxel_size=voxel)
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    tracemalloc.start()
    carve_hull(cameras, masks, voxel_size=voxel)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    fields, consistent = [], []
    for _ in range(config["repeats"]):
        wall = time.perf_counter()
        distance_fields(cameras, masks)
        fields.append(time.perf_counter() - wall)
        wall = time.perf_counter()
        consistent_fields(cameras, masks, hull.vertices, hull.faces, hull.voxel_size, 1)
        consistent.append(time.perf_counter() - wall)
    stats = hull.stats
    phases = [stats.get(k, 0.0) for k in ("seconds_sdf", "seconds_carve", "seconds_surface")]
    total = max(sum(phases), 1e-12)
    return {
        **config,
        "seconds": float(np.median(walls)),
        "cpu": float(min(cpus)),
        "phases": "/".join(f"{100 * p / total:.0f}" for p in phases),
        "peak_mb": peak / 2**20,
        "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "vertices": len(hull.vertices),
        "accuracy": accuracy(cameras, masks, hull, config["data"]),
        "fields": float(np.median(fields)),
        "consistent": float(np.median(consistent)),
    }


def run(config: dict) -> dict:
    """Run one configuration in a fresh single-threaded subprocess pinned to one core."""
    env = {**os.environ, **ONE_THREAD}
    cmd = [sys.executable, __file__, "--worker", json.dumps(config)]
    core = min(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    if core is not None and Path("/usr/bin/taskset").exists():
        cmd = ["taskset", "-c", str(core), *cmd]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed carves per config")
    parser.add_argument("--quick", action="store_true", help="only 8 views at 1600x1200")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(json.loads(args.worker))))
        return

    configs = []
    views = (8,) if args.quick else VIEWS
    sizes = ((1600, 1200),) if args.quick else SIZES
    for n in views:
        for width, height in sizes:
            for voxel in VOXELS:
                configs.append(
                    {"data": "synthetic", "views": n, "width": width, "height": height}
                    | {"voxel": voxel, "repeats": args.repeats}
                )
    if CRANE.is_dir():
        for voxel in VOXELS:
            configs.append(
                {"data": "crane", "frame": 0, "views": 8, "width": 1600, "height": 1200}
                | {"voxel": voxel, "repeats": args.repeats}
            )
    else:
        print(f"(crane data not found at {CRANE}: skipped)")

    header = (
        f"{'data':<9} {'views':>5} {'image':>9} {'voxel':>6} {'vertices':>8} "
        f"{'s/frame':>7} {'cpu s':>6} {'sdf/carve/surf %':>16} {'peak MB':>7} "
        f"{'rss MB':>6} {'fields s':>8} {'consist s':>9}  accuracy"
    )
    print(header)
    print("-" * len(header))
    for config in configs:
        r = run(config)
        print(
            f"{r['data']:<9} {r['views']:>5} {r['width']:>4}x{r['height']:<4} "
            f"{100 * r['voxel']:>4.1f}cm {r['vertices']:>8} {r['seconds']:>7.3f} "
            f"{r['cpu']:>6.3f} {r['phases']:>16} {r['peak_mb']:>7.1f} {r['maxrss_mb']:>6.0f} "
            f"{r['fields']:>8.3f} {r['consistent']:>9.3f}  {r['accuracy']}",
            flush=True,
        )


if __name__ == "__main__":
    main()
