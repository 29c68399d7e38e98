"""Up-front validation of a dataset: every problem as one line naming its file."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from perfcap.dataset import Dataset
from perfcap.errors import InputError


@dataclass
class CheckReport:
    """What :func:`check_dataset` found.

    Attributes
    ----------
    errors : list of str
        One line per problem, naming the file, camera or frame.
    missing : list of (str, int)
        Camera and frame of each absent silhouette accepted as a missing view.
    coverage : dict of str to float
        Mean foreground fraction of each view's silhouettes.
    model : str
        Short description of the reference model, or 'absent'.
    groundtruth : str
        Short description of the ground truth, or 'absent'.
    """

    errors: list[str] = field(default_factory=list)
    missing: list[tuple[str, int]] = field(default_factory=list)
    coverage: dict[str, float] = field(default_factory=dict)
    model: str = "absent"
    groundtruth: str = "absent"

    @property
    def ok(self) -> bool:
        return not self.errors


def check_dataset(
    dataset: Dataset,
    require_model: bool = False,
    allow_missing: bool = False,
    frames: Sequence[int] | None = None,
) -> CheckReport:
    """Read every input of a dataset once and report all problems.

    Parameters
    ----------
    dataset : Dataset
        An opened dataset (cameras are validated when it opens).
    require_model : bool
        Report a missing reference model as an error.
    allow_missing : bool
        Accept absent silhouette files as missing views (the hull carves with the
        other views) instead of reporting them as errors.
    frames : sequence of int, optional
        The frames whose silhouettes are read (default: all; ``[]``: none, only the
        cameras, the model and the ground truth). The workflow checks each frame apart,
        so that a corrected silhouette reruns only its frame.

    Returns
    -------
    CheckReport
    """
    report = CheckReport()
    frames = dataset.frames if frames is None else [int(f) for f in frames]
    for frame in frames:
        try:
            dataset.check_frame(frame)
        except InputError as exc:
            report.errors.append(str(exc))
            return report
    for cam in dataset.cameras if frames else []:
        fractions = []
        for frame in frames:
            if allow_missing and not dataset.silhouette_path(cam.name, frame).exists():
                report.missing.append((cam.name, frame))
                continue
            try:
                mask = dataset.silhouette(cam.name, frame)
            except InputError as exc:
                report.errors.append(f"camera {cam.name}, frame {frame}: {exc}")
                continue
            fraction = float(mask.mean())
            if fraction == 0.0:
                path = dataset.silhouette_path(cam.name, frame)
                report.errors.append(f"camera {cam.name}, frame {frame}: {path}: empty silhouette")
            fractions.append(fraction)
        report.coverage[cam.name] = float(np.mean(fractions)) if fractions else float("nan")
    if dataset.has_model():
        try:
            model = dataset.model()
            kind = "weights" if model.weights is not None else "part labels"
            report.model = f"{len(model.vertices)} vertices, {len(model.faces)} faces, {kind}"
        except InputError as exc:
            report.errors.append(str(exc))
            report.model = "unreadable"
    elif require_model:
        report.errors.append(f"{dataset.root / 'model' / 'mesh.ply'}: reference model not found")
    try:
        gt = dataset.groundtruth_joints()
    except InputError as exc:
        report.errors.append(str(exc))
        gt = None
    parts = []
    if gt is not None:
        frames = set(gt[0].tolist())
        missing = [f for f in dataset.frames if f not in frames]
        if missing:
            report.errors.append(
                f"{dataset.root / 'groundtruth' / 'joints.npz'}: no joints for frame(s) "
                f"{_ranges(missing)}"
            )
        parts.append(f"joints for {len(frames)} frames")
    meshes = sum(dataset.groundtruth_mesh_path(f) is not None for f in dataset.frames)
    if meshes:
        parts.append(f"meshes for {meshes} frames")
    if parts:
        report.groundtruth = ", ".join(parts)
    return report


def format_summary(dataset: Dataset, report: CheckReport) -> str:
    """One screen describing a dataset and its check."""
    frames = dataset.frames
    sizes = sorted({f"{c.width}x{c.height}" for c in dataset.cameras})
    lines = [
        f"dataset   {dataset.name} ({dataset.format}) at {dataset.root}",
        f"frames    {frames[0]}-{frames[-1]} ({len(frames)} frames, {dataset.fps:g} fps, "
        f"up {dataset.up})",
        f"cameras   {len(dataset.cameras)} at {', '.join(sizes)}",
    ]
    for cam in dataset.cameras:
        dist = "distortion" if cam.has_distortion else "no distortion"
        # A check of the cameras alone (no frame read) has no coverage to show.
        cov = report.coverage.get(cam.name)
        coverage = "" if cov is None else f"  silhouette {100 * cov:5.2f}%"
        lines.append(
            f"  {cam.name:<12} f={cam.K[0, 0]:8.1f} centre=({cam.centre[0]:+.2f}, "
            f"{cam.centre[1]:+.2f}, {cam.centre[2]:+.2f}) m{coverage}  {dist}"
        )
    if report.missing:
        views = sorted({cam for cam, _ in report.missing})
        lines.append(
            f"missing   {len(report.missing)} silhouette(s) accepted as missing views "
            f"({', '.join(views)})"
        )
    lines.append(f"model     {report.model}")
    lines.append(f"truth     {report.groundtruth}")
    lines.append("status    ok" if report.ok else f"status    {len(report.errors)} problem(s)")
    return "\n".join(lines)


def summarise_checks(dataset_check: str | Path, frame_checks: Sequence[str | Path]) -> str:
    """The summary of a dataset whose cameras, model and frames passed their checks.

    Parameters
    ----------
    dataset_check : path-like
        The check of the cameras, model and ground truth (:func:`format_summary` of a
        report without frames).
    frame_checks : sequence of path-like
        One passed check per frame.

    Returns
    -------
    str
        The dataset summary followed by one line counting the frames checked.
    """
    text = Path(dataset_check).read_text().rstrip("\n")
    return f"{text}\nchecked   silhouettes of {len(frame_checks)} frame(s), one check each\n"


def _ranges(values: list[int]) -> str:
    """Compact '1-3, 7' notation for a sorted list of ints."""
    out = []
    start = prev = values[0]
    for v in values[1:] + [None]:
        if v is not None and v == prev + 1:
            prev = v
            continue
        out.append(f"{start}" if start == prev else f"{start}-{prev}")
        if v is not None:
            start = prev = v
    return ", ".join(out)
