"""The paper's tables and figures, measured on synthetic sequences with ground truth.

Usage::

    python benchmarks/paper.py [--out results/paper] [--workdir DIR] [--quick]
        [--bvh ../shared/data/cmu/01_01.bvh] [--only table1_speed,fig6_bones,...]

Experiments (Huang, Boyer & Ilic, 3DV 2013, and DESIGN.md sections 7-8):

``table1_speed``
    Seconds per frame per stage (hull, partition, track) of ``huang2013`` on 8-view
    sequences of several motions, the CMU clip included.
``table2_shape``
    Silhouette overlap error, surface error, joint error and tracker seconds per frame of
    ``huang2013``, ``cagniart2010``, ``articulated_icp`` and a general-library baseline
    (trimesh's ``nricp_amberg`` from the previous fit to the hull, joints from a fixed
    linear regressor), on clean 8-view data and on noisy 8- and 4-view data (blobs, holes
    and a static occluder in one view).
``fig6_bones``
    Mean and standard deviation of six bone lengths on a fast motion with free joints
    (``track.lambda_l = 0``), against the ground truth.
``fig8_tradeoff``
    ``partition.keep_fraction`` against tracker seconds per frame and overlap error, with
    the partition, with it but without its distance criterion, and without any partition
    (the same energy on a uniform random fraction of all hull points).
``fig7_outliers``
    Phantom hull points dropped by the partition on 4-view crossed arms, and the surface
    error of the fit near phantom volume, with and without the distance criterion.
``scaling``
    Track seconds per frame against model vertices, patches, hull points and views, with
    the growth exponent of a log-log fit.
``views``
    Joint, surface and overlap error against the number of ring views.

Every table is written as CSV and Markdown, every figure as PNG (with its data as CSV and
Markdown), and ``README.md`` lists each with the configuration that produced it and the
wall time. Synthetic datasets are cached in ``--workdir`` (the cache of
``bench_track.make_dataset``, whose datasets and scoring this script reuses).
``--quick`` runs a tiny version of everything (3 frames, 320x240, few sweep points).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd
from bench_track import evaluate_sequence, make_dataset

from perfcap.config import section_defaults
from perfcap.dataset import Dataset, open_dataset
from perfcap.evaluate import (
    PHANTOM_DISTANCE,
    bone_lengths_by_part,
    joint_error,
    overlap_errors,
    partition_quality,
    surface_error,
)
from perfcap.io import read_mesh
from perfcap.pipeline import track_sequence
from perfcap.skeleton import CHILDREN, JOINT_NAMES, PARENTS, part_of_joint
from perfcap.stages import frame_masks
from perfcap.synth import write_synthetic_dataset

DEFAULT_BVH = Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu" / "01_01.bvh"
"""The CMU clip, where ``bench_track.py`` looks for it."""

BVH_START = 600
"""First BVH frame played (as in ``bench_track.make_dataset``)."""

SECTIONS = ("model", "hull", "partition", "track")
"""Parameter sections of an override dict (``bench_track``'s layout)."""

METHODS = ("huang2013", "cagniart2010", "articulated_icp")
NRICP = "nricp_amberg"
"""Name of the general-library baseline in the tables."""

BENCH_NOISE = {"blobs": 3, "blob_radius_px": 10.0, "holes": 3, "hole_radius_px": 6.0}
"""``bench_track.py --noise``: phantom blobs and holes in every view."""

OCCLUDED_NOISE = {**BENCH_NOISE, "occluder_fraction": 0.2, "occluder_views": [1]}
"""Blobs and holes in every view and a static occluder (20 % of the image sides) in view 1."""

QUALITY_SAMPLE = 8000
"""Hull points per frame on which Figure 7 measures the partition (exact point-to-surface
distances cost ~80 us per point; a uniform sample keeps the shares unbiased)."""

NEAR_PHANTOM = 0.05
"""Fitted vertices within this distance of a phantom hull point are 'near phantom volume'."""

BONES: dict[str, tuple[str, ...]] = {
    "upper arm": ("shoulder_l", "shoulder_r"),
    "forearm": ("elbow_l", "elbow_r"),
    "thigh": ("hip_l", "hip_r"),
    "shin": ("knee_l", "knee_r"),
    "torso": ("pelvis",),
    "head": ("neck",),
}
"""The six bones of Figure 6, each as the part joint(s) whose bone it is (both sides)."""

COST = {"huang2013": 1.0, "cagniart2010": 1.3, "articulated_icp": 1.1, NRICP: 3.0, "timed": 0.5}
"""Relative cost of one tracked frame (huang2013 with scoring = 1), for time estimates;
measured at 640x480 (noisy 4- and clean 8-view hulls; ``timed`` = stage times only)."""


# --------------------------------------------------------------------------- plan


@dataclass(frozen=True)
class Plan:
    """Sizes of every experiment: the full run or the quick smoke run."""

    size: tuple[int, int] = (640, 480)
    speed_size: tuple[int, int] = (1024, 768)
    speed_frames: int = 30
    speed_motions: tuple[str, ...] = (
        "walk",
        "jumping_jacks",
        "squat",
        "kick",
        "spin",
        "arms_cross",
        "bend",
        "bvh",
    )
    shape_frames: int = 20
    shape_motions: tuple[str, ...] = ("jumping_jacks", "kick", "bvh")
    shape_noisy_motions: tuple[str, ...] = ("jumping_jacks", "kick")
    nricp_steps: tuple[tuple[float, float, float, int], ...] = (
        (0.02, 0.0, 0.5, 3),
        (0.01, 0.0, 0.5, 2),
    )
    bones_frames: int = 30
    bones_motion: str = "kick"
    bones_speed: float = 2.0
    tradeoff_frames: int = 20
    keep_fractions: tuple[float, ...] = (0.1, 0.2, 0.3, 0.5, 0.7, 1.0)
    outlier_frames: int = 20
    scaling_frames: int = 10
    vertex_counts: tuple[int, ...] = (2000, 5000, 10000, 13380, 20000)
    patch_counts: tuple[int, ...] = (100, 150, 200, 300, 400)
    voxel_sizes: tuple[float, ...] = (0.03, 0.02, 0.015, 0.01, 0.0075)
    scaling_views: tuple[int, ...] = (4, 6, 8, 12, 16)
    views_frames: int = 20
    views: tuple[int, ...] = (2, 3, 4, 6, 8, 12)
    base: tuple[tuple[str, tuple[tuple[str, object], ...]], ...] = ()
    seconds_per_unit: float = 1.1

    def base_overrides(self) -> dict[str, dict]:
        """The overrides every experiment starts from (empty in the full run)."""
        return {section: dict(items) for section, items in self.base}


FULL = Plan()

QUICK = Plan(
    size=(320, 240),
    speed_size=(320, 240),
    speed_frames=3,
    speed_motions=("jumping_jacks", "bvh"),
    shape_frames=3,
    shape_motions=("jumping_jacks",),
    shape_noisy_motions=("jumping_jacks",),
    nricp_steps=((0.02, 0.0, 0.5, 1),),
    bones_frames=3,
    tradeoff_frames=3,
    keep_fractions=(0.3, 1.0),
    outlier_frames=3,
    scaling_frames=3,
    vertex_counts=(2000, 5000),
    patch_counts=(100, 200),
    voxel_sizes=(0.03, 0.02),
    scaling_views=(4, 8),
    views_frames=3,
    views=(3, 8),
    base=(("hull", (("voxel_size", 0.03),)), ("track", (("max_iterations", 4),))),
    seconds_per_unit=0.3,
)
"""The smoke run: every experiment and file, seconds instead of minutes."""


# --------------------------------------------------------------------------- datasets


@dataclass(frozen=True)
class DataSpec:
    """One synthetic sequence (all other ``synth`` parameters at the schema defaults)."""

    motion: str
    frames: int
    views: int = 8
    rig: str = "ring"
    size: tuple[int, int] = (640, 480)
    speed: float = 1.0
    noise: dict = field(default_factory=dict)

    def bench_compatible(self) -> bool:
        """Whether ``bench_track.make_dataset`` makes exactly this sequence."""
        rig = "humaneva" if self.views == 4 else "ring"
        return self.rig == rig and self.speed == 1.0 and self.noise in ({}, BENCH_NOISE)

    def folder(self) -> str:
        """Cache folder name of a sequence ``make_dataset`` does not make."""
        width, height = self.size
        name = f"{self.motion}_{self.rig}{self.views}v_{width}x{height}_{self.frames}f"
        name += f"_x{self.speed:g}"
        if self.noise:
            digest = hashlib.sha1(json.dumps(self.noise, sort_keys=True).encode()).hexdigest()
            name += f"_noise{digest[:8]}"
        return name

    def describe(self) -> str:
        """One line for the README."""
        width, height = self.size
        rig = "HumanEva corners" if self.rig == "humaneva" else "ring"
        motion = f"bvh (CMU 01_01 from frame {BVH_START})" if self.motion == "bvh" else self.motion
        speed = f", speed {self.speed:g}" if self.speed != 1.0 and self.motion != "bvh" else ""
        noise = f", noise {json.dumps(self.noise, sort_keys=True)}" if self.noise else ", clean"
        return (
            f"{motion}{speed}: {self.frames} frames (frame 0 = reference, {self.frames - 1} "
            f"tracked), {self.views} views ({rig}), {width}x{height}{noise}"
        )


def synth_params(spec: DataSpec, bvh: Path | None) -> dict:
    """The ``synth`` parameters of a sequence: schema defaults plus the spec."""
    params = section_defaults("synth")
    width, height = spec.size
    params.update(
        motion=spec.motion,
        frames=spec.frames,
        width=width,
        height=height,
        rig=spec.rig,
        cameras=spec.views,
        speed=spec.speed,
    )
    params["noise"].update(spec.noise)
    if spec.motion == "bvh":
        params.update(bvh=str(bvh), bvh_start=BVH_START)
    return params


def build_dataset(root: Path, spec: DataSpec, bvh: Path | None) -> Path:
    """The cached dataset of a spec, rendered on first use.

    Parameters
    ----------
    root : Path
        Cache folder.
    spec : DataSpec
    bvh : Path or None
        The CMU clip (needed for motion ``bvh``).

    Returns
    -------
    Path
        The dataset folder.
    """
    if spec.motion == "bvh" and bvh is None:
        raise FileNotFoundError("motion 'bvh' needs the CMU clip (--bvh)")
    if spec.bench_compatible():
        noisy = bool(spec.noise)
        clip = str(bvh) if bvh is not None else None  # the dataset.json records it (JSON)
        return make_dataset(root, spec.motion, spec.frames, spec.views, spec.size, noisy, clip)
    out = root / spec.folder()
    if not (out / "dataset.json").exists():
        write_synthetic_dataset(out, synth_params(spec, bvh), name=out.name)
    return out


def overrides(base: dict[str, dict] | None = None, **sections: dict) -> dict[str, dict]:
    """An override dict in ``bench_track``'s layout: ``base`` updated section by section."""
    out = {s: dict((base or {}).get(s, {})) for s in SECTIONS}
    for section, values in sections.items():
        out[section].update(values)
    return out


def describe_overrides(ov: dict[str, dict]) -> str:
    """``section.key=value`` pairs of an override dict, or 'defaults'."""
    pairs = [f"{s}.{k}={v}" for s in SECTIONS for k, v in ov[s].items()]
    return ", ".join(pairs) if pairs else "all parameters at their defaults"


# --------------------------------------------------------------------------- run context


@dataclass
class Report:
    """What one experiment wrote and how it was made (a README section)."""

    key: str
    title: str
    files: list[str] = field(default_factory=list)
    config: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0
    estimate: float = 0.0


@dataclass
class Context:
    """Where to write, where to cache and how big to run."""

    out: Path
    workdir: Path
    plan: Plan
    bvh: Path | None

    def dataset(self, spec: DataSpec) -> Dataset:
        """Open (and render on first use) a spec's dataset."""
        return open_dataset(build_dataset(self.workdir, spec, self.bvh))

    def overrides(self, **sections: dict) -> dict[str, dict]:
        """The plan's base overrides updated with an experiment's own."""
        return overrides(self.plan.base_overrides(), **sections)

    def motions(self, motions: Iterable[str]) -> list[str]:
        """The motions that can be played (``bvh`` only with the CMU clip)."""
        return [m for m in motions if m != "bvh" or self.bvh is not None]


# --------------------------------------------------------------------------- scoring


def score_frame(
    ds: Dataset,
    frame: int,
    vertices: np.ndarray,
    joints: np.ndarray,
    truth: np.ndarray,
    masks: list[np.ndarray | None] | None = None,
) -> dict[str, float]:
    """Joint, surface and overlap error of one frame's fit (``bench_track`` conventions).

    Parameters
    ----------
    ds : Dataset
        With ground-truth joints and meshes.
    frame : int
    vertices : (V, 3) float, metres
        Fitted vertices (reference-model topology).
    joints : (15, 3) float, metres
    truth : (F, 15, 3) float, metres
        Ground-truth joints of every frame.
    masks : list of (H, W) bool or None, optional
        Observed silhouettes (read when omitted).

    Returns
    -------
    dict
        ``joint_mm``, ``surface_mm``, ``surface_p95_mm`` and ``overlap_pct``.
    """
    masks = frame_masks(ds, frame) if masks is None else masks
    tv, tf, _ = read_mesh(ds.groundtruth_mesh_path(frame))
    mean, p95 = surface_error(vertices, tv, tf)
    overlap = overlap_errors(ds.cameras, vertices, ds.model().faces, masks)
    return {
        "joint_mm": 1000.0 * joint_error(joints, truth[frame]),
        "surface_mm": 1000.0 * mean,
        "surface_p95_mm": 1000.0 * p95,
        "overlap_pct": float(np.nanmean(overlap)),
    }


def status_summary(statuses: Iterable[str]) -> str:
    """``'ok 19, retried 1'``: how many frames ended with each status."""
    names, counts = np.unique(list(statuses), return_counts=True)
    return ", ".join(f"{n} {c}" for n, c in zip(names, counts, strict=True))


def summarise_scores(frames: pd.DataFrame, seconds: str = "seconds") -> dict:
    """Sequence summary of per-frame scores, with the keys of ``evaluate_sequence``."""
    return {
        "joint": frames["joint_mm"].mean() / 1000.0,
        "surf": frames["surface_mm"].mean() / 1000.0,
        "p95": frames["surface_p95_mm"].mean() / 1000.0,
        "overlap": frames["overlap_pct"].mean(),
        "secs": float(frames[seconds].median()),
        "iters": float(frames["iterations"].mean()) if "iterations" in frames else np.nan,
        "status": status_summary(frames["status"]),
        "targets": float(frames["targets"].median()) if "targets" in frames else np.nan,
    }


def record_sequence(
    ds: Dataset, method: str, ov: dict[str, dict]
) -> tuple[pd.DataFrame, np.ndarray]:
    """Track a dataset and record per-frame stage times, sizes and joint errors.

    Parameters
    ----------
    ds : Dataset
    method : str
        ``track.method``.
    ov : dict
        Overrides per section (``model``, ``hull``, ``partition``, ``track``).

    Returns
    -------
    frames : pandas.DataFrame
        One row per tracked frame: ``frame``, ``hull_points``, ``targets``, ``vertices``,
        ``patches``, ``hull_s``, ``partition_s``, ``track_s`` (pipeline stages), ``fit_s``
        (the tracker's own timer), ``iterations``, ``status``, ``joint_mm``.
    joints : (F, 15, 3) float, metres
        Fitted joints of the tracked frames.
    """
    _, truth = ds.groundtruth_joints()
    rows, joints = [], []
    for out in track_sequence(
        ds,
        model_options=ov["model"] or None,
        hull_options=ov["hull"] or None,
        partition_options=ov["partition"] or None,
        track_options={"method": method, **ov["track"]},
    ):
        fit, keep = out.fit, out.targets.get("keep")
        rows.append(
            {
                "frame": out.frame,
                "hull_points": out.hull_points,
                "targets": int(np.count_nonzero(keep)) if keep is not None else out.hull_points,
                "vertices": len(fit.vertices),
                "patches": len(fit.state.R),
                **{f"{stage}_s": s for stage, s in out.seconds.items()},
                "fit_s": fit.seconds,
                "iterations": fit.iterations,
                "status": fit.status,
                "joint_mm": 1000.0 * joint_error(fit.state.joints, truth[out.frame]),
            }
        )
        joints.append(fit.state.joints)
    return pd.DataFrame(rows), np.asarray(joints)


# --------------------------------------------------------------------------- output


def format_cell(value: object, digits: int) -> str:
    """A Markdown table cell: floats rounded, NaN as a dash."""
    if isinstance(value, float | np.floating):
        return "–" if not np.isfinite(value) else f"{value:.{digits}f}"
    return str(value)


def markdown_table(df: pd.DataFrame, digits: int | dict[str, int] = 2) -> str:
    """A DataFrame as a GitHub Markdown table (numbers right-aligned)."""
    widths = dict(digits) if isinstance(digits, dict) else {}
    default = digits if isinstance(digits, int) else 2
    numeric = [pd.api.types.is_numeric_dtype(df[c]) for c in df.columns]
    for column, is_number in zip(df.columns, numeric, strict=True):
        values = df[column].to_numpy(dtype=float) if is_number else np.array([])
        finite = values[np.isfinite(values)]
        if is_number and len(finite) and np.all(finite == np.round(finite)):
            widths.setdefault(column, 0)  # counts stored as floats (medians, means of ints)
    lines = [
        "| " + " | ".join(map(str, df.columns)) + " |",
        "|" + "|".join("---:" if n else "---" for n in numeric) + "|",
    ]
    for row in df.itertuples(index=False):
        cells = [
            format_cell(v, widths.get(c, default)) for c, v in zip(df.columns, row, strict=True)
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_table(
    out: Path,
    stem: str,
    title: str,
    df: pd.DataFrame,
    notes: Iterable[str] = (),
    digits: int | dict[str, int] = 2,
    extra: Iterable[tuple[str, pd.DataFrame]] = (),
) -> list[str]:
    """Write ``stem.csv`` (full precision) and ``stem.md`` (rounded, with notes).

    ``extra`` adds more (heading, table) sections to the Markdown file only.

    Returns
    -------
    list of str
        The file names written.
    """
    df.to_csv(out / f"{stem}.csv", index=False)
    parts = [f"# {title}", "", *notes, "" if notes else "", markdown_table(df, digits)]
    for heading, table in extra:
        parts += ["", f"## {heading}", "", markdown_table(table, digits)]
    (out / f"{stem}.md").write_text("\n".join(parts) + "\n")
    return [f"{stem}.csv", f"{stem}.md"]


def pyplot():
    """matplotlib's pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, out: Path, stem: str) -> str:
    """Save a figure as ``stem.png`` and close it; returns the file name."""
    fig.savefig(out / f"{stem}.png", dpi=120, bbox_inches="tight")
    pyplot().close(fig)
    return f"{stem}.png"


# --------------------------------------------------------------------------- Table I


def table_speed(ctx: Context, report: Report) -> None:
    """Table I: seconds per frame per stage of ``huang2013`` on 8-view sequences."""
    plan, ov = ctx.plan, ctx.overrides()
    rows = []
    for motion in ctx.motions(plan.speed_motions):
        spec = DataSpec(motion, plan.speed_frames, 8, "ring", plan.speed_size)
        frames, _ = record_sequence(ctx.dataset(spec), "huang2013", ov)
        means = frames[["hull_s", "partition_s", "track_s"]].mean()
        rows.append(
            {
                "sequence": motion,
                "frames": len(frames),
                "views": spec.views,
                "patches": int(frames["patches"].iloc[0]),
                "vertices": int(frames["vertices"].iloc[0]),
                "hull_points": float(frames["hull_points"].median()),
                "targets": float(frames["targets"].median()),
                "hull_s": means["hull_s"],
                "partition_s": means["partition_s"],
                "track_s": means["track_s"],
                "total_s": float(means.sum()),
                "iterations": float(frames["iterations"].mean()),
                "joint_mm": float(frames["joint_mm"].mean()),
                "status": status_summary(frames["status"]),
            }
        )
        report.config.append(f"`{motion}`: {spec.describe()}")
    df = pd.DataFrame(rows)
    notes = [
        "Seconds per tracked frame, mean over frames, measured inside one process "
        "(`perfcap.pipeline.track_sequence`): hull = carving from the silhouettes, "
        "partition = classifier + grouping + subsampling, track = the tracker including "
        "the silhouette distance fields. The paper: 8 views, 125-223 patches, "
        "3.55-6.07 s per frame.",
    ]
    report.config.append(f"method huang2013; overrides: {describe_overrides(ov)}")
    report.files += write_table(ctx.out, "table1_speed", report.title, df, notes, digits=3)


# --------------------------------------------------------------------------- Table II


def joint_regressor(
    vertices: np.ndarray, faces: np.ndarray, joints: np.ndarray, labels: np.ndarray, k: int = 48
) -> np.ndarray:
    """A fixed linear joint regressor fitted once on the reference mesh.

    Joint j is an affine combination of the ``k`` reference vertices nearest to it among
    the parts that meet at it (its own part, its parent's and its children's): the
    weights reproduce the joint exactly in the reference pose (four equality constraints:
    position and weights summing to one), and among those, minimise
    ``sum_i w_i^2 / s_i`` with Gaussian locality ``s_i``. Affine weights make the
    regressor exact under any rigid motion of those vertices.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    faces : (F, 3) int
        Unused; kept so the regressor is a function of the whole reference mesh.
    joints : (15, 3) float, metres
    labels : (V,) int
        Part of each vertex.
    k : int
        Vertices per joint.

    Returns
    -------
    (15, V) float
        ``joints = W @ vertices``.
    """
    del faces
    W = np.zeros((len(joints), len(vertices)))
    parts = part_of_joint(np.arange(len(joints)))
    for j, joint in enumerate(joints):
        near = {int(parts[j]), *(int(parts[c]) for c in CHILDREN[j])}
        if PARENTS[j] >= 0:
            near.add(int(parts[PARENTS[j]]))
        candidates = np.flatnonzero(np.isin(labels, list(near)))
        distance = np.linalg.norm(vertices[candidates] - joint, axis=1)
        order = np.argsort(distance)[:k]
        index, d = candidates[order], distance[order]
        s = np.exp(-((d / max(d.max(), 1e-9)) ** 2))
        A = np.vstack([vertices[index].T, np.ones(len(index))])  # (4, k)
        b = np.append(joint, 1.0)
        W[j, index] = s * (A.T @ np.linalg.solve((A * s) @ A.T, b))
    return W


def nricp_sequence(ds: Dataset, steps: Iterable[Iterable[float]], ov: dict[str, dict]) -> dict:
    """The general-library baseline: ``trimesh.registration.nricp_amberg`` per frame.

    Each frame deforms the previous frame's fit (the reference mesh at the first frame)
    towards the frame's visual hull mesh (closest points on its triangles, normal
    weighting with its vertex normals), with the given few steps; joints come from
    :func:`joint_regressor`. Seconds per frame cover the registration and the regressor.

    Returns
    -------
    dict
        The keys of ``bench_track.evaluate_sequence`` that Table II uses.
    """
    import trimesh
    from trimesh.registration import nricp_amberg

    from perfcap.hull import carve_hull

    ref = ds.model()
    W = joint_regressor(ref.vertices, ref.faces, ref.joints, ref.labels)
    _, truth = ds.groundtruth_joints()
    steps = [list(s) for s in steps]
    previous, rows = ref.vertices.copy(), []
    for frame in ds.frames[1:]:
        masks = frame_masks(ds, frame)
        hull = carve_hull(ds.cameras, masks, frame=frame, **ov["hull"])
        start = time.perf_counter()
        status = "no-targets"
        if not hull.empty:
            target = trimesh.Trimesh(
                hull.vertices, hull.faces, vertex_normals=hull.normals, process=False
            )
            source = trimesh.Trimesh(previous, ref.faces, process=False)
            moved = np.asarray(nricp_amberg(source, target, steps=steps, distance_threshold=0.1))
            status = "ok" if np.all(np.isfinite(moved)) else "diverged"
            previous = moved if status == "ok" else previous
        joints = W @ previous
        seconds = time.perf_counter() - start
        scores = score_frame(ds, frame, previous, joints, truth, masks)
        rows.append({"frame": frame, "seconds": seconds, "status": status, **scores})
    return summarise_scores(pd.DataFrame(rows))


def shape_conditions(plan: Plan) -> list[tuple[str, int, str, dict, tuple[str, ...]]]:
    """Table II's conditions: (name, views, rig, noise, motions)."""
    return [
        ("clean, 8 views", 8, "ring", {}, plan.shape_motions),
        ("noisy, 8 views", 8, "ring", OCCLUDED_NOISE, plan.shape_noisy_motions),
        ("noisy, 4 views", 4, "humaneva", OCCLUDED_NOISE, plan.shape_noisy_motions),
    ]


def shape_row(condition: str, spec: DataSpec, method: str, m: dict) -> dict:
    """One Table II row from an ``evaluate_sequence``-style summary."""
    return {
        "condition": condition,
        "views": spec.views,
        "motion": spec.motion,
        "method": method,
        "frames": spec.frames - 1,
        "overlap_pct": float(m["overlap"]),
        "surface_mm": 1000.0 * float(m["surf"]),
        "surface_p95_mm": 1000.0 * float(m["p95"]),
        "joint_mm": 1000.0 * float(m["joint"]),
        "seconds_per_frame": float(m["secs"]),
        "status": m["status"],
    }


def table_shape(ctx: Context, report: Report) -> None:
    """Table II: shape and pose accuracy of the four methods under three conditions."""
    plan, ov = ctx.plan, ctx.overrides()
    rows = []
    for condition, views, rig, noise, motions in shape_conditions(plan):
        for motion in ctx.motions(motions):
            spec = DataSpec(motion, plan.shape_frames, views, rig, plan.size, noise=noise)
            ds = ctx.dataset(spec)
            for method in METHODS:
                m = evaluate_sequence(ds, method, ov)
                rows.append(shape_row(condition, spec, method, m))
            rows.append(shape_row(condition, spec, NRICP, nricp_sequence(ds, plan.nricp_steps, ov)))
            report.config.append(f"{condition}, `{motion}`: {spec.describe()}")
    df = pd.DataFrame(rows)
    metrics = ["overlap_pct", "surface_mm", "surface_p95_mm", "joint_mm", "seconds_per_frame"]
    aggregate = {m: (m, "mean") for m in metrics}
    means = (
        df.groupby(["condition", "views", "method"], sort=False)
        .agg(frames=("frames", "sum"), **aggregate)
        .reset_index()
        .assign(motion="mean", status="")
    )
    table = pd.concat([df, means[df.columns]], ignore_index=True)
    notes = [
        "Overlap error: the fitted mesh rendered into every view against the *observed* "
        "(noisy) silhouettes, |XOR| / |observed|, mean over views and frames. Surface "
        "error: fitted vertices to the ground-truth surface. Joint error: 14 joints, "
        "HumanEva style. Seconds per frame: median of the tracker's own timer "
        "(FitResult.seconds; for nricp_amberg the registration plus the joint "
        "regressor), hull carving excluded. Rows with motion `mean` average the motions.",
        f"nricp_amberg: trimesh {trimesh_version()} `nricp_amberg(source=previous fit, "
        f"target=hull mesh, steps={[list(s) for s in plan.nricp_steps]}, "
        "distance_threshold=0.1)` (steps are [smoothness ws, landmark wl, normal wn, "
        "iterations]); joints by a fixed affine regressor of the 48 reference vertices "
        "nearest each joint in its adjacent parts, fitted once on the reference mesh.",
    ]
    report.notes += notes[1:]
    report.config.append(
        f"methods {', '.join(METHODS)}, {NRICP}; overrides: {describe_overrides(ov)}; "
        f"noise = {json.dumps(OCCLUDED_NOISE, sort_keys=True)} (occluder in camera 1)"
    )
    summary = means[["condition", "method", *metrics]]
    report.files += write_table(
        ctx.out,
        "table2_shape",
        report.title,
        table,
        notes,
        extra=[("Mean over motions", summary)],
    )


def trimesh_version() -> str:
    """The installed trimesh's version."""
    import trimesh

    return trimesh.__version__


# --------------------------------------------------------------------------- Figure 6


def bone_statistics(joints: np.ndarray, label: str) -> list[dict]:
    """Mean and SD (cm) of the six bones, both sides pooled and per side."""
    lengths = bone_lengths_by_part(joints)
    rows = []
    for bone, names in BONES.items():
        series = {name: 100.0 * lengths[JOINT_NAMES.index(name)] for name in names}
        sides = {"pooled": np.concatenate(list(series.values()))}
        if len(names) == 2:
            sides.update(left=series[names[0]], right=series[names[1]])
        for side, values in sides.items():
            rows.append(
                {
                    "method": label,
                    "bone": bone,
                    "side": side,
                    "mean_cm": float(values.mean()),
                    "sd_cm": float(values.std()),
                }
            )
    return rows


def plot_bones(df: pd.DataFrame, out: Path, stem: str, title: str) -> str:
    """Grouped bars of bone lengths with SD error bars (both sides pooled)."""
    plt = pyplot()
    pooled = df[df["side"] == "pooled"]
    labels = list(dict.fromkeys(pooled["method"]))
    x = np.arange(len(BONES))
    width = 0.8 / len(labels)
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for i, label in enumerate(labels):
        rows = pooled[pooled["method"] == label].set_index("bone").loc[list(BONES)]
        ax.bar(
            x + (i - (len(labels) - 1) / 2) * width,
            rows["mean_cm"],
            width,
            yerr=rows["sd_cm"],
            capsize=3,
            label=label,
        )
    ax.set_xticks(x, list(BONES))
    ax.set_ylabel("bone length (cm), mean ± SD over frames")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    return save_figure(fig, out, stem)


def figure_bones(ctx: Context, report: Report) -> None:
    """Figure 6: bone lengths without a bone-length constraint on a fast motion."""
    plan = ctx.plan
    spec = DataSpec(plan.bones_motion, plan.bones_frames, 8, "ring", plan.size, plan.bones_speed)
    ds = ctx.dataset(spec)
    _, truth = ds.groundtruth_joints()
    free = ctx.overrides(track={"lambda_l": 0.0})
    runs = [
        ("huang2013, lambda_l=0", "huang2013", free),
        ("cagniart2010", "cagniart2010", free),
        ("huang2013, lambda_l=100 (default)", "huang2013", ctx.overrides()),
    ]
    rows = bone_statistics(truth[ds.frames[1:]], "ground truth")
    for label, method, ov in runs:
        frames, joints = record_sequence(ds, method, ov)
        rows += bone_statistics(joints, label)
        report.config.append(f"{label}: method {method}; overrides: {describe_overrides(ov)}")
    df = pd.DataFrame(rows)
    report.config.insert(0, spec.describe())
    title = (
        f"Bone lengths, {spec.motion} at speed {spec.speed:g}, {spec.views} views, "
        f"{spec.frames - 1} frames"
    )
    notes = [
        "Bone = distance between a part's joint and its first child (torso: pelvis-neck, "
        "head: neck-head). `pooled` = both sides' frames together; the figure shows it.",
    ]
    report.files += write_table(ctx.out, "fig6_bones", report.title, df, notes)
    report.files.append(plot_bones(df, ctx.out, "fig6_bones", title))


# --------------------------------------------------------------------------- Figure 8


def unpartitioned_sequence(
    ds: Dataset, fraction: float, ov: dict[str, dict], seed: int = 0
) -> dict:
    """``huang2013``'s energy without the partition, on a random fraction of the hull.

    Every frame keeps a uniform random ``fraction`` of all hull points (seeded by
    ``seed`` and the frame), each free to match any patch; the bone, skeleton and
    silhouette terms are the defaults'. The tracking loop of
    :func:`perfcap.pipeline.track_sequence` without its partition step.

    Returns
    -------
    dict
        The keys of ``bench_track.evaluate_sequence`` that Figure 8 uses.
    """
    from perfcap import track as tr
    from perfcap.hull import carve_hull
    from perfcap.model import model_from_dataset
    from perfcap.silhouette import distance_fields

    model = model_from_dataset(ds, **ov["model"])
    pm = tr.patch_model(model)
    opts = tr.TrackOptions(**{**ov["track"], "method": "huang2013"})
    state = tr.rest_state(pm, model.joints)
    _, truth = ds.groundtruth_joints()
    rows = []
    for frame in ds.frames[1:]:
        masks = frame_masks(ds, frame)
        hull = carve_hull(ds.cameras, masks, frame=frame, **ov["hull"])
        rng = np.random.default_rng([seed, frame])
        n = len(hull.vertices)
        keep = np.sort(rng.choice(n, size=int(round(fraction * n)), replace=False))
        targets = tr.unrestricted_targets(hull.vertices[keep], hull.normals[keep])
        fields = distance_fields(ds.cameras, masks) if opts.lambda_s > 0 else None
        fit = tr.track_frame(pm, targets, state, opts, fields)
        state = fit.state
        scores = score_frame(ds, frame, fit.vertices, fit.state.joints, truth, masks)
        rows.append(
            {
                "seconds": fit.seconds,
                "iterations": fit.iterations,
                "status": fit.status,
                "targets": len(keep),
                **scores,
            }
        )
    return summarise_scores(pd.DataFrame(rows))


def tradeoff_row(variant: str, fraction: float, m: dict) -> dict:
    """One Figure 8 row."""
    return {
        "variant": variant,
        "keep_fraction": fraction,
        "targets": float(m["targets"]),
        "track_s": float(m["secs"]),
        "overlap_pct": float(m["overlap"]),
        "surface_mm": 1000.0 * float(m["surf"]),
        "joint_mm": 1000.0 * float(m["joint"]),
        "status": m["status"],
    }


def plot_tradeoff(df: pd.DataFrame, out: Path, stem: str, title: str) -> str:
    """Track seconds and overlap error against the kept fraction, one line per variant."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for variant, rows in df.groupby("variant", sort=False):
        for ax, column in zip(axes, ("track_s", "overlap_pct"), strict=True):
            ax.plot(rows["keep_fraction"], rows[column], marker="o", label=variant)
    axes[0].set_ylabel("track seconds per frame (median)")
    axes[1].set_ylabel("silhouette overlap error (%)")
    for ax in axes:
        ax.set_xlabel("kept fraction x")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, out, stem)


def figure_tradeoff(ctx: Context, report: Report) -> None:
    """Figure 8: speed and accuracy against the share of on-bone targets kept."""
    plan = ctx.plan
    spec = DataSpec("jumping_jacks", plan.tradeoff_frames, 8, "ring", plan.size)
    ds = ctx.dataset(spec)
    rows = []
    for f in plan.keep_fractions:
        with_partition = ctx.overrides(partition={"keep_fraction": f})
        m = evaluate_sequence(ds, "huang2013", with_partition)
        rows.append(tradeoff_row("partition", f, m))
        no_distance = ctx.overrides(partition={"keep_fraction": f, "distance_factor": 0.0})
        m = evaluate_sequence(ds, "huang2013", no_distance)
        rows.append(tradeoff_row("partition, distance_factor 0", f, m))
        rows.append(tradeoff_row("no partition", f, unpartitioned_sequence(ds, f, ctx.overrides())))
    df = pd.DataFrame(rows)
    report.config += [
        spec.describe(),
        f"method huang2013 throughout; base overrides: {describe_overrides(ctx.overrides())}",
        "`partition`: partition.keep_fraction = x (defaults otherwise); "
        "`partition, distance_factor 0`: the same without the distance criterion; "
        "`no partition`: a uniform random fraction x of all hull points, any target may "
        "match any patch (seeded per frame)",
    ]
    report.notes.append(
        "Without the partition: cagniart2010 has no subsampling option and also drops the "
        "bone term, so it would not isolate the partition. The `no partition` curve keeps "
        "huang2013's energy (bone, skeleton and silhouette terms) and replaces only the "
        "partition by uniform subsampling of the hull at the same fraction; "
        "`distance_factor 0` keeps the partition but not its distance outlier test."
    )
    notes = [
        "track_s: median of the tracker's own timer (FitResult.seconds). With the "
        "partition, x is the share of on-bone points kept (near-joint points are all "
        "kept, outliers dropped); without it, the share of all hull points.",
    ]
    title = (
        f"Trade-off, {spec.motion}, {spec.views} views, {spec.frames - 1} frames; x = "
        "partition.keep_fraction (on-bone points kept), without partition: share of all points"
    )
    report.files += write_table(ctx.out, "fig8_tradeoff", report.title, df, notes, digits=3)
    report.files.append(plot_tradeoff(df, ctx.out, "fig8_tradeoff", title))


# --------------------------------------------------------------------------- Figure 7


def phantom_points(points: np.ndarray, tv: np.ndarray, tf: np.ndarray) -> np.ndarray:
    """Hull points farther than :data:`PHANTOM_DISTANCE` from the true surface."""
    from perfcap.proximity import closest_points

    _, distance, _ = closest_points(points, tv, tf)
    return points[distance > PHANTOM_DISTANCE]


def near_phantom_error(
    vertices: np.ndarray, phantoms: np.ndarray, tv: np.ndarray, tf: np.ndarray
) -> tuple[float, int]:
    """Mean distance (m) to the true surface of the fitted vertices near phantom volume.

    Returns
    -------
    error : float, metres
        NaN when no vertex lies within :data:`NEAR_PHANTOM` of a phantom point.
    count : int
        Vertices near phantom volume.
    """
    from scipy.spatial import cKDTree

    from perfcap.proximity import closest_points

    if len(phantoms) == 0:
        return float("nan"), 0
    d, _ = cKDTree(phantoms).query(vertices, distance_upper_bound=NEAR_PHANTOM)
    near = vertices[np.isfinite(d)]
    if len(near) == 0:
        return float("nan"), 0
    _, distance, _ = closest_points(near, tv, tf)
    return float(distance.mean()), len(near)


def quality_sample(n: int, frame: int, size: int = QUALITY_SAMPLE) -> np.ndarray:
    """Indices of a seeded uniform sample of a frame's ``n`` hull points (all if fewer)."""
    if n <= size:
        return np.arange(n)
    return np.sort(np.random.default_rng([1, frame]).choice(n, size=size, replace=False))


def outlier_frames(
    ds: Dataset, method: str, ov: dict[str, dict], phantom_cache: dict[int, np.ndarray]
) -> pd.DataFrame:
    """Per-frame partition quality and surface errors of one tracked sequence."""
    _, truth = ds.groundtruth_joints()
    parts = np.load(ds.root / "groundtruth" / "mesh_parts.npy")
    rows = []
    for out in track_sequence(
        ds,
        model_options=ov["model"] or None,
        hull_options=ov["hull"] or None,
        partition_options=ov["partition"] or None,
        track_options={"method": method, **ov["track"]},
    ):
        tv, tf, _ = read_mesh(ds.groundtruth_mesh_path(out.frame))
        points = np.asarray(out.targets["points"], dtype=np.float64)
        index = quality_sample(len(points), out.frame)
        scale = len(points) / max(len(index), 1)
        if out.frame not in phantom_cache:
            phantom_cache[out.frame] = phantom_points(points[index], tv, tf)
        phantoms = phantom_cache[out.frame]
        quality = {"part_accuracy": np.nan, "phantom_recall": np.nan, "true_dropped": np.nan}
        dropped = np.nan
        if "group" in out.targets:
            part, group = out.targets["part"][index], out.targets["group"][index]
            quality = partition_quality(points[index], part, group, tv, tf, parts)
            dropped = quality["phantom_recall"] * len(phantoms) * scale if len(phantoms) else 0.0
        near, count = near_phantom_error(out.fit.vertices, phantoms, tv, tf)
        rows.append(
            {
                "hull_points": len(points),
                "phantom_points": len(phantoms) * scale,
                "phantom_dropped": dropped,
                **quality,
                "near_vertices": count,
                "near_phantom_mm": 1000.0 * near,
                "surface_mm": 1000.0 * surface_error(out.fit.vertices, tv, tf)[0],
                "joint_mm": 1000.0 * joint_error(out.fit.state.joints, truth[out.frame]),
            }
        )
    return pd.DataFrame(rows)


def plot_outliers(df: pd.DataFrame, out: Path, stem: str, title: str) -> str:
    """Phantom and true-surface points dropped, and surface error near phantom volume."""
    plt = pyplot()
    panels = [
        ("phantom_recall", 100.0, "phantom hull points dropped (%)"),
        ("true_dropped", 100.0, "true-surface hull points dropped (%)"),
        ("near_phantom_mm", 1.0, "fit's surface error near phantom volume (mm)"),
    ]
    conditions = list(dict.fromkeys(df["condition"]))
    variants = list(dict.fromkeys(df["variant"]))
    x, width = np.arange(len(conditions)), 0.8 / len(variants)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for ax, (column, scale, label) in zip(axes, panels, strict=True):
        for i, variant in enumerate(variants):
            rows = df[df["variant"] == variant].set_index("condition").loc[conditions]
            offset = (i - (len(variants) - 1) / 2) * width
            ax.bar(x + offset, scale * rows[column].fillna(0.0), width, label=variant)
        ax.set_xticks(x, conditions)
        ax.set_ylabel(label, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=len(variants), fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return save_figure(fig, out, stem)


def figure_outliers(ctx: Context, report: Report) -> None:
    """Figure 7: outlier rejection of the partition on a 4-view sequence with phantoms."""
    plan = ctx.plan
    variants = [
        ("huang2013, distance_factor 1 (default)", "huang2013", {}),
        ("huang2013, distance_factor 0", "huang2013", {"distance_factor": 0.0}),
        ("cagniart2010 (no partition)", "cagniart2010", {}),
    ]
    rows = []
    for condition, noise in (("clean", {}), ("blobs + holes", BENCH_NOISE)):
        spec = DataSpec("arms_cross", plan.outlier_frames, 4, "humaneva", plan.size, noise=noise)
        ds, cache = ctx.dataset(spec), {}
        report.config.append(f"{condition}: {spec.describe()}")
        for variant, method, partition in variants:
            frames = outlier_frames(ds, method, ctx.overrides(partition=partition), cache)
            # The first tracked frame has no previous fit to measure distances from.
            mean = frames.iloc[1:].mean(numeric_only=True) if len(frames) > 1 else frames.mean()
            rows.append({"condition": condition, "variant": variant, **mean.to_dict()})
    df = pd.DataFrame(rows)
    report.config.append(
        f"base overrides: {describe_overrides(ctx.overrides())}; variants set "
        "partition.distance_factor (0 switches the criterion off) or track.method"
    )
    notes = [
        f"Per-frame means over the tracked frames after the first (where the distance "
        "criterion is never applied, as there is no previous fit). Phantom points: hull "
        "points farther than "
        f"{100 * PHANTOM_DISTANCE:g} cm from the true surface; phantom_recall: their share "
        "in the partition's outlier group; true_dropped: share of points within 1 cm of the "
        "true surface put there; part_accuracy: of the kept points within 1 cm "
        "(`perfcap.evaluate.partition_quality`). near_phantom_mm: mean distance to the "
        f"true surface of the fitted vertices within {100 * NEAR_PHANTOM:g} cm of a phantom "
        "point (near_vertices of them); cagniart2010 has no partition (dashes; its bars 0). "
        f"Distances to the true surface are measured on a seeded uniform sample of "
        f"{QUALITY_SAMPLE} hull points per frame (the same for every variant); "
        "phantom_points and phantom_dropped are scaled back to the whole hull.",
    ]
    title = (
        f"Outlier rejection, arms_cross, 4 views (HumanEva rig), {plan.outlier_frames - 1} frames"
    )
    report.files += write_table(ctx.out, "fig7_outliers", report.title, df, notes, digits=3)
    report.files.append(plot_outliers(df, ctx.out, "fig7_outliers", title))


# --------------------------------------------------------------------------- scaling


def resampled_body(vertices: int, build: str = "average"):
    """The built-in body at about ``vertices`` vertices.

    ``track`` (5000) and ``full`` (13380) are the asset's own resolutions. Fewer or
    in-between counts are a quadric-edge-collapse decimation of the full body by pymeshlab
    with ``optimalplacement=False``, so every vertex is a full-body vertex and keeps its
    skinning weights exactly; more than the full body is a midpoint subdivision of the
    asset resolution whose fourfold vertex count is nearest (weights interpolated).

    Returns
    -------
    perfcap.body.Body
    """
    import pymeshlab
    import trimesh
    from scipy.spatial import cKDTree

    from perfcap.body import load_body
    from perfcap.skeleton import parts_from_weights

    full, track = load_body(build, "full"), load_body(build, "track")
    for body in (track, full):
        if len(body.vertices) == vertices:
            return body
    if vertices > len(full.vertices):
        base = min((track, full), key=lambda b: abs(4 * len(b.vertices) - vertices))
        v, f, attr = trimesh.remesh.subdivide(
            base.vertices, base.faces, vertex_attributes={"weights": base.weights}
        )
        weights = attr["weights"] / attr["weights"].sum(axis=1, keepdims=True)
        return replace(
            base, vertices=v, faces=f, weights=weights, labels=parts_from_weights(weights)
        )
    ms = pymeshlab.MeshSet()
    ms.add_mesh(
        pymeshlab.Mesh(vertex_matrix=full.vertices, face_matrix=full.faces.astype(np.int32))
    )
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=2 * vertices - 4,
        preservetopology=True,
        optimalplacement=False,
        preservenormal=True,
    )
    mesh = ms.current_mesh()
    v, f = mesh.vertex_matrix().astype(np.float64), mesh.face_matrix().astype(np.int64)
    _, index = cKDTree(full.vertices).query(v)
    return replace(
        full, vertices=v, faces=f, weights=full.weights[index], labels=full.labels[index]
    )


def model_variant(ds: Dataset, vertices: int) -> Dataset:
    """The dataset with its reference model replaced by the body at ``vertices`` vertices.

    The variant folder links the original's silhouettes, cameras and ground truth and
    holds its own ``model/``: the resampled body posed at frame 0 by the sequence's own
    motion (as :func:`perfcap.synth.write_synthetic_dataset` poses the tracking body).
    """
    from perfcap.dataset import write_model
    from perfcap.synth import make_sequence

    out = ds.root.parent / f"{ds.root.name}_model{vertices}"
    if not (out / "model" / "mesh.ply").exists():
        params = ds.meta["synthetic"]["params"]
        seq = make_sequence(params)
        body = resampled_body(vertices, params["build"])
        out.mkdir(exist_ok=True)
        for name in ("dataset.json", "cameras.json", "silhouettes", "groundtruth"):
            link = out / name
            if not link.exists():
                link.symlink_to(ds.root / name)
        tmp = out / "model.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        write_model(tmp, seq.vertices(0, body), body.faces, seq.joints[0], body.weights)
        tmp.rename(out / "model")
    return open_dataset(out)


def mean_edge(ds: Dataset) -> tuple[float, float]:
    """Mean edge length (m) of the reference mesh and its coefficient of variation."""
    ref = ds.model()
    corners = ref.vertices[ref.faces]
    lengths = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2)
    return float(lengths.mean()), float(lengths.std() / lengths.mean())


def scaling_row(
    sweep: str, parameter: str, value: float, ds: Dataset, frames: pd.DataFrame
) -> dict:
    """One scaling point: medians over the tracked frames."""
    med = frames.median(numeric_only=True)
    edge, spread = mean_edge(ds)
    return {
        "sweep": sweep,
        "parameter": parameter,
        "value": value,
        "vertices": med["vertices"],
        "mean_edge_mm": 1000.0 * edge,
        "edge_cv": spread,
        "patches": med["patches"],
        "hull_points": med["hull_points"],
        "targets": med["targets"],
        "hull_s": med["hull_s"],
        "partition_s": med["partition_s"],
        "track_s": med["track_s"],
        "fit_s": med["fit_s"],
        "iterations": med["iterations"],
        "s_per_iteration": float((frames["fit_s"] / frames["iterations"].clip(lower=1)).median()),
        "joint_mm": frames["joint_mm"].mean(),
    }


SWEEP_AXES = {
    "vertices": "vertices",
    "patches": "patches",
    "hull points": "hull_points",
    "views": "value",
}
"""Quantity on the x axis of each scaling sweep (a column of the scaling table)."""


def growth_exponent(x: np.ndarray, y: np.ndarray) -> float:
    """Slope of ``log y`` against ``log x`` (least squares); NaN with fewer than 2 points."""
    ok = (np.asarray(x) > 0) & (np.asarray(y) > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(np.asarray(x)[ok]), np.log(np.asarray(y)[ok]), 1)[0])


def sweep_exponents(df: pd.DataFrame) -> pd.DataFrame:
    """Growth exponents of track, per-iteration and hull seconds per scaling sweep."""
    rows = []
    for sweep, column in SWEEP_AXES.items():
        part = df[df["sweep"] == sweep]
        rows.append(
            {
                "sweep": sweep,
                "x": column if column != "value" else "views",
                "track_exponent": growth_exponent(part[column], part["track_s"]),
                "per_iteration_exponent": growth_exponent(part[column], part["s_per_iteration"]),
                "hull_exponent": growth_exponent(part[column], part["hull_s"]),
            }
        )
    return pd.DataFrame(rows)


def log_ticks(ax, x: Iterable[float], y: np.ndarray) -> None:
    """Plain-number ticks on log axes: at the data's x values and at four y levels."""
    from matplotlib.ticker import NullFormatter

    x = np.asarray(list(x), dtype=float)
    y = np.asarray(y, dtype=float)
    y = y[np.isfinite(y) & (y > 0)]
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_minor_formatter(NullFormatter())
    ax.set_xticks(x, [f"{v:g}" for v in x])
    if len(y):
        levels = np.geomspace(y.min(), y.max(), 4) if y.max() > y.min() else y[:1]
        ax.set_yticks(levels, [f"{v:.3g}" for v in levels])


def plot_scaling(df: pd.DataFrame, out: Path, stem: str, title: str) -> str:
    """Log-log track (and hull) seconds per sweep, growth exponents in the legends."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 8))
    for ax, (sweep, column) in zip(axes.ravel(), SWEEP_AXES.items(), strict=True):
        rows = df[df["sweep"] == sweep].sort_values(column)
        series = [("track_s", "track", "o-"), ("s_per_iteration", "track / iteration", "^:")]
        if sweep in ("hull points", "views"):
            series.append(("hull_s", "hull", "s--"))
        for y, label, style in series:
            k = growth_exponent(rows[column], rows[y])
            ax.loglog(rows[column], rows[y], style, label=f"{label}: t ~ x^{k:.2f}")
        log_ticks(ax, rows[column], rows[[y for y, _, _ in series]].to_numpy())
        ax.set_xlabel(column.replace("_", " ") if column != "value" else "views")
        ax.set_ylabel("seconds per frame (median)")
        ax.set_title(sweep, fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, out, stem)


def scaling(ctx: Context, report: Report) -> None:
    """Track time per frame against model vertices, patches, hull points and views."""
    plan = ctx.plan
    spec = DataSpec("jumping_jacks", plan.scaling_frames, 8, "ring", plan.size)
    ds, ov, rows = ctx.dataset(spec), ctx.overrides(), []
    for n in plan.vertex_counts:
        variant = model_variant(ds, n)
        frames, _ = record_sequence(variant, "huang2013", ov)
        rows.append(scaling_row("vertices", "model vertices (body)", n, variant, frames))
    for n in plan.patch_counts:
        frames, _ = record_sequence(ds, "huang2013", ctx.overrides(model={"n_patches": n}))
        rows.append(scaling_row("patches", "model.n_patches", n, ds, frames))
    for size in plan.voxel_sizes:
        frames, _ = record_sequence(ds, "huang2013", ctx.overrides(hull={"voxel_size": size}))
        rows.append(scaling_row("hull points", "hull.voxel_size", size, ds, frames))
    for views in plan.scaling_views:
        view_spec = DataSpec("jumping_jacks", plan.scaling_frames, views, "ring", plan.size)
        view_ds = ctx.dataset(view_spec)
        frames, _ = record_sequence(view_ds, "huang2013", ov)
        rows.append(scaling_row("views", "ring cameras", views, view_ds, frames))
    df = pd.DataFrame(rows)
    exponents = sweep_exponents(df)
    df["track_exponent"] = df["sweep"].map(exponents.set_index("sweep")["track_exponent"])
    report.config += [
        f"base: {spec.describe()}; method huang2013; overrides: {describe_overrides(ov)}",
        f"vertices: the built-in body resampled to {list(plan.vertex_counts)} vertices "
        "(5000 and 13380 are the asset's track and full meshes; smaller: pymeshlab quadric "
        "decimation of the full body keeping original vertices; larger: midpoint "
        "subdivision), posed at frame 0; same hull and patch count",
        f"patches: model.n_patches in {list(plan.patch_counts)}",
        f"hull points: hull.voxel_size in {list(plan.voxel_sizes)} m",
        f"views: ring rigs of {list(plan.scaling_views)} cameras, same motion, frames and size",
    ]
    notes = [
        "Medians over the tracked frames. track_s: the pipeline's track stage (silhouette "
        "distance fields included); fit_s: the tracker's own timer; s_per_iteration: fit_s "
        "over EM iterations. Growth exponents: slope of np.polyfit(log x, log seconds, 1). "
        "The tracker's scales (initial and minimum sigma, convergence threshold, candidate "
        "radius) are in mean edges, so a mesh's edge length and regularity (mean_edge_mm, "
        "edge_cv) change its iterations as well as its cost per iteration: read the "
        "vertices sweep through s_per_iteration and iterations, not track_s alone.",
    ]
    extra = [("Growth exponents", exponents)]
    report.files += write_table(ctx.out, "scaling", report.title, df, notes, 3, extra)
    title = f"Scaling of huang2013, {spec.motion}, {plan.scaling_frames - 1} frames per point"
    report.files.append(plot_scaling(df, ctx.out, "scaling", title))


# --------------------------------------------------------------------------- views


def plot_views(df: pd.DataFrame, out: Path, stem: str, title: str) -> str:
    """Joint, surface and overlap error against the number of views."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    columns = [("joint_mm", "joint error (mm)"), ("surface_mm", "surface error (mm)")]
    columns.append(("overlap_pct", "overlap error (%)"))
    for ax, (column, label) in zip(axes, columns, strict=True):
        ax.plot(df["views"], df[column], "o-")
        ax.set_xlabel("views (ring)")
        ax.set_ylabel(label)
        ax.set_xticks(df["views"])
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, out, stem)


def views(ctx: Context, report: Report) -> None:
    """Accuracy of ``huang2013`` against the number of views of a ring rig."""
    plan, ov, rows = ctx.plan, ctx.overrides(), []
    for n in plan.views:
        spec = DataSpec("jumping_jacks", plan.views_frames, n, "ring", plan.size)
        m = evaluate_sequence(ctx.dataset(spec), "huang2013", ov)
        rows.append(
            {
                "views": n,
                "joint_mm": 1000.0 * m["joint"],
                "surface_mm": 1000.0 * m["surf"],
                "surface_p95_mm": 1000.0 * m["p95"],
                "overlap_pct": m["overlap"],
                "track_s": m["secs"],
                "targets": m["targets"],
                "status": m["status"],
            }
        )
    df = pd.DataFrame(rows)
    report.config += [
        f"jumping_jacks, {plan.views_frames} frames, {plan.size[0]}x{plan.size[1]}, clean, "
        f"ring rigs of {list(plan.views)} cameras",
        f"method huang2013; overrides: {describe_overrides(ov)}",
    ]
    notes = [
        "Scored by `bench_track.evaluate_sequence`: means over tracked frames; track_s is "
        "the median of the tracker's own timer.",
    ]
    title = f"Accuracy against views, jumping_jacks, {plan.views_frames - 1} frames"
    report.files += write_table(ctx.out, "views", report.title, df, notes)
    report.files.append(plot_views(df, ctx.out, "views", title))


# --------------------------------------------------------------------------- runner


@dataclass(frozen=True)
class Experiment:
    """One table or figure: how to run it and how much work it is."""

    key: str
    title: str
    run: Callable[[Context, Report], None]
    units: Callable[[Plan, int], float]
    """Work in huang2013-frame equivalents, from the plan and the number of BVH motions."""


def _shape_units(plan: Plan, bvh: int) -> float:
    per_frame = sum(COST[m] for m in (*METHODS, NRICP))
    clean = len(plan.shape_motions) - (1 - bvh) * ("bvh" in plan.shape_motions)
    motions = clean + 2 * len(plan.shape_noisy_motions)
    return motions * (plan.shape_frames - 1) * per_frame


def _scaling_units(plan: Plan, bvh: int) -> float:
    points = (
        len(plan.vertex_counts)
        + len(plan.patch_counts)
        + len(plan.voxel_sizes)
        + len(plan.scaling_views)
    )
    return points * (plan.scaling_frames - 1) * COST["timed"] * 1.5


EXPERIMENTS: tuple[Experiment, ...] = (
    Experiment(
        "table1_speed",
        "Table I: seconds per frame per stage (huang2013, 8 views)",
        table_speed,
        lambda p, b: (
            (len(p.speed_motions) - (1 - b) * ("bvh" in p.speed_motions))
            * (p.speed_frames - 1)
            * COST["timed"]
        ),
    ),
    Experiment(
        "table2_shape",
        "Table II: shape and pose accuracy (clean 8 views, noisy 8 and 4 views)",
        table_shape,
        _shape_units,
    ),
    Experiment(
        "fig6_bones",
        "Figure 6: bone lengths without a bone-length constraint",
        figure_bones,
        lambda p, b: 3 * (p.bones_frames - 1) * COST["timed"] * 1.3,
    ),
    Experiment(
        "fig8_tradeoff",
        "Figure 8: kept on-bone targets against speed and overlap error",
        figure_tradeoff,
        lambda p, b: 3 * len(p.keep_fractions) * (p.tradeoff_frames - 1),
    ),
    Experiment(
        "fig7_outliers",
        "Figure 7: outlier rejection by the partition (4 views, crossed arms)",
        figure_outliers,
        lambda p, b: 2 * 3 * (p.outlier_frames - 1) * 1.5,
    ),
    Experiment(
        "scaling",
        "Scaling: track time against vertices, patches, hull points and views",
        scaling,
        _scaling_units,
    ),
    Experiment(
        "views",
        "Accuracy against the number of views",
        views,
        lambda p, b: len(p.views) * (p.views_frames - 1) * 1.2,
    ),
)


def environment() -> list[str]:
    """Lines describing the machine and software of the run."""
    import importlib.metadata as md

    versions = []
    for package in ("perfcap", "numpy", "scipy", "trimesh", "pymeshlab", "scikit-learn"):
        try:
            versions.append(f"{package} {md.version(package)}")
        except md.PackageNotFoundError:
            versions.append(f"{package} ?")
    return [
        f"Python {platform.python_version()} on {platform.platform()}, "
        f"{os.cpu_count()} CPUs (load average {os.getloadavg()[0]:.2f} at the start)",
        ", ".join(versions),
    ]


def write_readme(
    out: Path, reports: list[Report], total: float, argv: list[str], env: list[str], quick: bool
) -> None:
    """``README.md`` of the output folder: every table/figure, its configuration, times."""
    lines = [
        "# perfcap: the paper's experiments on synthetic sequences",
        "",
        f"Made by `python benchmarks/paper.py {' '.join(argv)}`"
        f"{' (QUICK smoke run: tiny sizes, numbers not meaningful)' if quick else ''}.",
        f"Whole run: {total:.1f} s wall time.",
        "",
        *[f"- {line}" for line in env],
        "- Synthetic data: the built-in MakeHuman body (build `average`), +Z up; every "
        "`synth` parameter not named here is at its schema default (config/README.md). "
        "Wall times include rendering datasets that were not yet cached.",
        "",
        "| experiment | files | wall time (s) | estimate (s) |",
        "|---|---|---:|---:|",
    ]
    for r in reports:
        files = ", ".join(f"[{f}]({f})" for f in r.files)
        lines.append(f"| {r.title} | {files} | {r.seconds:.1f} | {r.estimate:.0f} |")
    for r in reports:
        lines += ["", f"## {r.title}", "", f"Files: {', '.join(r.files)}; {r.seconds:.1f} s.", ""]
        lines += [f"- {c}" for c in r.config]
        lines += ["", *r.notes] if r.notes else []
    (out / "README.md").write_text("\n".join(lines) + "\n")


def run(ctx: Context, experiments: list[Experiment], argv: list[str]) -> list[Report]:
    """Run experiments in order, printing estimated and actual times; write the README."""
    env = environment()
    bvh = int(ctx.bvh is not None)
    units = [e.units(ctx.plan, bvh) for e in experiments]
    rate = ctx.plan.seconds_per_unit
    print(
        f"estimated total: {rate * sum(units):.0f} s ({len(experiments)} experiments)", flush=True
    )
    start, reports, done = time.perf_counter(), [], 0.0
    for experiment, work in zip(experiments, units, strict=True):
        report = Report(experiment.key, experiment.title, estimate=rate * work)
        print(f"\n== {experiment.title}: estimated {report.estimate:.0f} s", flush=True)
        t0 = time.perf_counter()
        experiment.run(ctx, report)
        report.seconds = time.perf_counter() - t0
        reports.append(report)
        done += work
        rate = (time.perf_counter() - start) / max(done, 1e-9)
        left = rate * (sum(units) - done)
        print(
            f"   done in {report.seconds:.1f} s: {', '.join(report.files)}; "
            f"estimated remaining {left:.0f} s",
            flush=True,
        )
        write_readme(ctx.out, reports, time.perf_counter() - start, argv, env, ctx.plan is QUICK)
    total = time.perf_counter() - start
    write_readme(ctx.out, reports, total, argv, env, ctx.plan is QUICK)
    print(f"\nall done in {total:.1f} s; see {ctx.out / 'README.md'}", flush=True)
    return reports


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line options."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/paper", help="output folder")
    parser.add_argument("--workdir", help="cache of synthetic datasets (default: a temp folder)")
    parser.add_argument("--quick", action="store_true", help="tiny version of everything")
    parser.add_argument("--bvh", default=str(DEFAULT_BVH), help="the CMU clip for motion 'bvh'")
    keys = ",".join(e.key for e in EXPERIMENTS)
    parser.add_argument("--only", help=f"comma-separated subset of {keys}")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    """Run the experiments named on the command line."""
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    workdir = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="paper_"))
    workdir.mkdir(parents=True, exist_ok=True)
    bvh = Path(args.bvh) if args.bvh and Path(args.bvh).is_file() else None
    if bvh is None:
        print(f"note: {args.bvh} not found; sequences of motion 'bvh' are left out", flush=True)
    wanted = set(args.only.split(",")) if args.only else {e.key for e in EXPERIMENTS}
    unknown = wanted - {e.key for e in EXPERIMENTS}
    if unknown:
        raise SystemExit(f"--only: unknown experiment(s) {', '.join(sorted(unknown))}")
    ctx = Context(out, workdir, QUICK if args.quick else FULL, bvh)
    run(ctx, [e for e in EXPERIMENTS if e.key in wanted], argv)


if __name__ == "__main__":
    main()
