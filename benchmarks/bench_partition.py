"""Measure the partition stage: part accuracy, phantom rejection and speed per classifier.

Usage: ``python benchmarks/bench_partition.py [--width 1024] [--height 768] [--frames 6]
[--voxel 0.01] [--workdir DIR]``.

For ``jumping_jacks``, ``arms_cross`` and ``boxing`` (one cycle each at 30 fps, natural
speed), seen by 8 views (ring) and 4 views (the HumanEva corner rig), it synthesises a
dataset, carves the visual hull of ``--frames`` frames spread over the cycle (the
arms_cross ones include the crossing) and partitions it with every classifier. The
previous fit is the ground-truth mesh of frame f-1 reduced to the tracking model's ~5000
vertices (the model's vertices are a subset of the full mesh's; they are matched at
frame 0), labelled with ``groundtruth/mesh_parts.npy``; the motion allowance of the
distance criterion is the ground truth's per-vertex motion from f-2 to f-1.

A hull point's true part is the part of the nearest point of a dense sampling of frame
f's ground-truth surface (each sample takes the part of its triangle's vertex with the
largest barycentric weight). Columns:

- ``s/frame``: train + predict (+ distance test) seconds per frame, full hull;
- ``acc``: part accuracy over all hull points; ``acc1cm``: over points within 1 cm of the
  true surface; ``accin``: over the points not put in the outlier group (what tracking
  gets);
- ``bone/joint/out``: shares of the groups;
- ``recall``: phantom points (farther than 3 cm from the true surface) in the outlier
  group; ``prec``: phantom share of the outlier group; ``drop1cm``: points within 1 cm of
  the true surface put in the outlier group.

Criteria: ``post`` = posterior only (the paper); ``post+dist`` = and the distance
criterion with the observed motion; ``post+dist0`` = distance criterion without the
motion term; ``post+dist+sup`` = the distance criterion except for points that some view
sees where the previous fit explains nothing (``partition.support``, the default). Rows
``knn k=`` and ``knn factor=`` vary the default's neighbours and distance factor (with
the distance criterion). Counts are summed over the frames. A last table times
``partition_frame`` for a 5000-vertex fit and 10000 hull points (target: under 0.2 s
with the default).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from perfcap import partition as pt
from perfcap.config import section_defaults
from perfcap.dataset import open_dataset
from perfcap.hull import carve_hull
from perfcap.io import read_mesh
from perfcap.synth import write_synthetic_dataset

MOTIONS = {"jumping_jacks": 39, "arms_cross": 90, "boxing": 90}
"""Frames of one cycle at 30 fps (periods 1.3 s, 3 s and 3 s)."""
RIGS = {"8 views": ("ring", 8), "4 views": ("humaneva", 4)}
SURFACE_SAMPLES = 300_000
NEAR, PHANTOM = 0.01, 0.03
CRITERIA = ("post", "post+dist", "post+dist0", "post+dist+sup")
SWEEP_NEIGHBOURS = (3, 5, 10, 20, 40)
SWEEP_FACTORS = (1.0, 1.25, 1.5, 2.0, 3.0)


def make_dataset(root: Path, motion: str, rig: str, cameras: int, args) -> Path:
    """Synthesise (or reuse) one sequence."""
    path = root / f"{motion}_{rig}{cameras}_{args.width}x{args.height}"
    if (path / "dataset.json").is_file():
        return path
    params = section_defaults("synth")
    params.update(
        motion=motion,
        frames=MOTIONS[motion],
        rig=rig,
        cameras=cameras,
        width=args.width,
        height=args.height,
    )
    write_synthetic_dataset(path, params, name=path.name)
    return path


def eval_frames(motion: str, count: int) -> list[int]:
    """Frames spread over the cycle, from frame 2 (f-2 must exist)."""
    n = MOTIONS[motion]
    frames = np.linspace(2, n - 2, count).round().astype(int)
    if motion == "arms_cross":  # make sure a frame with the forearms crossed is in
        frames[np.argmin(np.abs(frames - n // 2))] = n // 2
    return sorted(set(frames.tolist()))


def surface_truth(vertices: np.ndarray, faces: np.ndarray, parts: np.ndarray, seed: int):
    """Dense surface samples of a mesh and their parts."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    samples, face = trimesh.sample.sample_surface(mesh, SURFACE_SAMPLES, seed=seed)
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[face], samples)
    return cKDTree(samples), parts[faces[face, np.argmax(bary, axis=1)]]


def new_counts() -> dict[str, float]:
    keys = ("n", "ok", "near", "ok_near", "phantom", "out", "out_ph", "out_near", "bone", "ok_in")
    return dict.fromkeys(("seconds", "frames", "joint", *keys), 0.0)


def accumulate(c: dict, part, group, truth, dist, seconds) -> None:
    near, phantom, out = dist < NEAR, dist > PHANTOM, group == pt.GROUP_OUTLIER
    ok = part == truth
    c["seconds"] += seconds
    c["frames"] += 1
    c["n"] += len(part)
    c["ok"] += ok.sum()
    c["near"] += near.sum()
    c["ok_near"] += (ok & near).sum()
    c["ok_in"] += (ok & ~out).sum()
    c["phantom"] += phantom.sum()
    c["out"] += out.sum()
    c["out_ph"] += (out & phantom).sum()
    c["out_near"] += (out & near).sum()
    c["bone"] += (group == pt.GROUP_BONE).sum()
    c["joint"] += (group == pt.GROUP_JOINT).sum()


def row(c: dict) -> str:
    def frac(a, b):
        return c[a] / c[b] if c[b] else float("nan")

    return (
        f"{c['seconds'] / c['frames']:8.3f} {frac('ok', 'n'):6.3f} {frac('ok_near', 'near'):7.3f} "
        f"{c['ok_in'] / (c['n'] - c['out']):6.3f} "
        f"{frac('bone', 'n'):5.2f} {frac('joint', 'n'):5.2f} {frac('out', 'n'):5.3f} "
        f"{frac('out_ph', 'phantom'):7.3f} {frac('out_ph', 'out'):6.3f} "
        f"{frac('out_near', 'near'):8.4f}"
    )


def evaluate_sequence(path: Path, motion: str, args) -> tuple[dict, dict, dict]:
    """Counts per (classifier, criterion) and per sweep setting, and a timing sample."""
    ds = open_dataset(path)
    model = ds.model()
    gt_parts = np.load(path / "groundtruth" / "mesh_parts.npy").astype(np.int64)
    full0, _, _ = read_mesh(ds.groundtruth_mesh_path(0))
    gap, track = cKDTree(full0).query(model.vertices)
    assert gap.max() < 1e-5, "model vertices are not a subset of the full mesh"
    labels = gt_parts[track]
    corners = model.vertices[model.faces]
    edge = float(np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).mean())
    sweep = {("k", k): new_counts() for k in SWEEP_NEIGHBOURS}
    sweep.update({("factor", x): new_counts() for x in SWEEP_FACTORS})
    counts = {(m, c): new_counts() for m in pt.METHODS for c in CRITERIA}
    sample = {}
    for f in eval_frames(motion, args.frames):
        masks = [ds.silhouette(cam.name, f) for cam in ds.cameras]
        hull = carve_hull(ds.cameras, masks, voxel_size=args.voxel, frame=f)
        verts, gt_faces, _ = read_mesh(ds.groundtruth_mesh_path(f))
        tree, sample_parts = surface_truth(verts, gt_faces, gt_parts, seed=f)
        dist, nearest = tree.query(hull.vertices)
        truth = sample_parts[nearest]
        prev = read_mesh(ds.groundtruth_mesh_path(f - 1))[0][track]
        prev2 = read_mesh(ds.groundtruth_mesh_path(f - 2))[0][track]
        motion_allow = pt.observed_motion(prev, prev2)
        sample.setdefault("points", hull.vertices)
        sample.setdefault("normals", hull.normals)
        sample.setdefault("prev", prev)
        sample.setdefault("labels", labels)
        t0 = time.perf_counter()
        margin = pt.support_margin(pt.DEFAULTS, edge)
        supported = pt.unexplained_support(
            hull.vertices, ds.cameras, masks, prev, model.faces, margin
        )
        support_seconds = time.perf_counter() - t0
        for method in pt.METHODS:
            t0 = time.perf_counter()
            fitted = pt.train_classifier(prev, labels, method, seed=0)
            part, prob = pt.classify(hull.vertices, fitted)
            t1 = time.perf_counter()
            group = pt.assign_groups(prob)
            accumulate(counts[method, "post"], part, group, truth, dist, t1 - t0)
            for criterion, allow in (
                ("post+dist", motion_allow),
                ("post+dist0", None),
                ("post+dist+sup", motion_allow),
            ):
                t2 = time.perf_counter()
                far, _ = pt.distance_outliers(
                    hull.vertices, fitted, pt.DEFAULTS["distance_factor"], edge, allow
                )
                extra = 0.0
                if criterion == "post+dist+sup":
                    far &= ~supported
                    extra = support_seconds
                g = group.copy()
                g[far] = pt.GROUP_OUTLIER
                seconds = t1 - t0 + time.perf_counter() - t2 + extra
                # Accuracy is the classifier's, so rejected points keep their arg-max part.
                accumulate(counts[method, criterion], part, g, truth, dist, seconds)
        # Sensitivity of the default (knn + distance) to its two parameters.
        for k in SWEEP_NEIGHBOURS:
            t0 = time.perf_counter()
            fitted = pt.train_classifier(prev, labels, "knn", neighbours=k)
            part, prob = pt.classify(hull.vertices, fitted)
            far, _ = pt.distance_outliers(
                hull.vertices, fitted, pt.DEFAULTS["distance_factor"], edge, motion_allow
            )
            group = pt.assign_groups(prob)
            group[far] = pt.GROUP_OUTLIER
            accumulate(sweep["k", k], part, group, truth, dist, time.perf_counter() - t0)
        t0 = time.perf_counter()
        fitted = pt.train_classifier(prev, labels, "knn")
        part, prob = pt.classify(hull.vertices, fitted)
        seconds = time.perf_counter() - t0
        for factor in SWEEP_FACTORS:
            t0 = time.perf_counter()
            far, _ = pt.distance_outliers(hull.vertices, fitted, factor, edge, motion_allow)
            group = pt.assign_groups(prob)
            group[far] = pt.GROUP_OUTLIER
            seconds_all = seconds + time.perf_counter() - t0
            accumulate(sweep["factor", factor], part, group, truth, dist, seconds_all)
    return counts, sweep, sample


def time_partition(sample: dict, n_points: int, repeats: int) -> dict[str, float]:
    """Median seconds of partition_frame per classifier on ``n_points`` hull points."""
    rng = np.random.default_rng(0)
    pick = rng.choice(
        len(sample["points"]), size=min(n_points, len(sample["points"])), replace=False
    )
    points, normals = sample["points"][pick], sample["normals"][pick]
    out = {}
    for method in pt.METHODS:
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            pt.partition_frame(
                points, normals, sample["prev"], sample["labels"], classifier=method, frame=1
            )
            times.append(time.perf_counter() - t0)
        out[method] = float(np.median(times))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1024)
    parser.add_argument("--height", type=int, default=768)
    parser.add_argument("--frames", type=int, default=6, help="evaluated frames per sequence")
    parser.add_argument("--voxel", type=float, default=0.01, help="hull voxel size, metres")
    parser.add_argument("--workdir", type=Path, help="keep (and reuse) the datasets here")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.workdir or Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        header = (
            f"{'classifier':<17} {'criterion':<11} {'s/frame':>8} {'acc':>6} {'acc1cm':>7} "
            f"{'accin':>6} "
            f"{'bone':>5} {'joint':>5} {'out':>5} {'recall':>7} {'prec':>6} {'drop1cm':>8}"
        )
        timing_sample = None
        for motion in MOTIONS:
            for rig_name, (rig, cameras) in RIGS.items():
                path = make_dataset(root, motion, rig, cameras, args)
                counts, sweep, sample = evaluate_sequence(path, motion, args)
                timing_sample = timing_sample or sample
                c0 = next(iter(counts.values()))
                print(
                    f"\n{motion}, {rig_name} ({rig}), {args.width}x{args.height}, "
                    f"voxel {args.voxel} m, frames {eval_frames(motion, args.frames)}: "
                    f"{c0['n'] / c0['frames']:.0f} hull points/frame, "
                    f"{c0['phantom'] / c0['n']:.1%} phantom (>3 cm), "
                    f"{c0['near'] / c0['n']:.1%} within 1 cm"
                )
                print(header)
                for (method, criterion), c in counts.items():
                    print(f"{method:<17} {criterion:<11} {row(c)}")
                for (what, value), c in sweep.items():
                    label = f"knn k={value}" if what == "k" else f"knn factor={value:g}"
                    print(f"{label:<17} {'post+dist':<11} {row(c)}")
        times = time_partition(timing_sample, 10_000, args.repeats)
        print(
            f"\npartition_frame, {len(timing_sample['prev'])}-vertex fit, 10000 hull points "
            f"(median of {args.repeats}):"
        )
        for method, seconds in times.items():
            mark = " (default)" if method == pt.DEFAULTS["classifier"] else ""
            print(f"{method:<17} {seconds:8.3f} s{mark}")


if __name__ == "__main__":
    main()
