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
        Accept missing or unreadable silhouettes as missing views (the hull carves with
        the other views) instead of reporting them as errors; also implied by the
        dataset's ``missing_views = "skip"`` policy.
    frames : sequence of int, optional
        The frames whose silhouettes are read. Default: all, with the cameras, the model
        and the ground truth; ``[]``: no frame, only the cameras, the model and the ground
        truth; a list of frames: their silhouettes only. The workflow checks each frame
        of a block apart and writes one check per frame.

    Returns
    -------
    CheckReport
    """
    report = CheckReport()
    # A frame's check reads its silhouettes only: the model and ground truth are the
    # dataset's check (the workflow checks every frame, and a model check costs ~1 s).
    whole = frames is None or not len(frames)
    if whole:
        # A recording's takes and plates, checked with the cameras.
        report.errors += getattr(dataset, "recording_problems", list)()
    if frames is None and dataset.format == "video" and not dataset.has_silhouettes():
        frames = []  # not segmented yet: the silhouettes stage makes them
    frames = dataset.frames if frames is None else [int(f) for f in frames]
    for frame in frames:
        try:
            dataset.check_frame(frame)
        except InputError as exc:
            report.errors.append(str(exc))
            return report
    skip = allow_missing or dataset.missing_views == "skip"
    for cam in dataset.cameras if frames else []:
        fractions = []
        for frame in frames:
            try:
                mask = dataset.silhouette(cam.name, frame)
            except InputError as exc:
                if skip:
                    report.missing.append((cam.name, frame))
                else:
                    report.errors.append(f"camera {cam.name}, frame {frame}: {exc}")
                continue
            fraction = float(mask.mean())
            if fraction == 0.0:
                path = dataset.silhouette_path(cam.name, frame)
                report.errors.append(f"camera {cam.name}, frame {frame}: {path}: empty silhouette")
            fractions.append(fraction)
        report.coverage[cam.name] = float(np.mean(fractions)) if fractions else float("nan")
    if not whole:
        return report
    if dataset.has_model():
        try:
            model = dataset.model()
            kind = "weights" if model.weights is not None else "part labels"
            report.model = f"{len(model.vertices)} vertices, {len(model.faces)} faces, {kind}"
        except InputError as exc:
            report.errors.append(str(exc))
            report.model = "unreadable"
        else:
            where = dataset.root / "model" / "mesh.ply"
            problems = model_problems(model, where)
            if not problems:
                first = dataset.frames[0]
                try:
                    masks = [dataset.silhouette(c.name, first) for c in dataset.cameras]
                except InputError:
                    # A bad first-frame silhouette is that frame's check to name.
                    masks = None
                if masks is not None:
                    problems = placement_problems(model, where, dataset.cameras, masks, first)
            report.errors += problems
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


#: A supplied model with more than this fraction of its vertices outside some view's
#: silhouette of the first frame (by more than :data:`PLACEMENT_EDGES` mean edges) is
#: not registered to the first frame.
MAX_OUTSIDE = 0.1

#: Tolerance of the placement check and of a joint outside the mesh, in mean edge
#: lengths of the model (a silhouette's edge noise and a rig's joint placement stay
#: well within it).
PLACEMENT_EDGES = 2.0


def model_problems(model, where: Path) -> list[str]:
    """What is wrong with a supplied model's surface and skeleton, one line each.

    The mesh must be closed, consistently oriented and outward (positive volume); every
    joint inside it, within :data:`PLACEMENT_EDGES` mean edges.

    Parameters
    ----------
    model : perfcap.dataset.ReferenceModel
    where : Path
        The mesh file, named in the messages.

    Returns
    -------
    list of str
    """
    from perfcap.hull import mesh_volume
    from perfcap.model import mean_edge_length, mesh_edges
    from perfcap.proximity import signed_distances
    from perfcap.skeleton import JOINT_NAMES

    faces = np.asarray(model.faces, dtype=np.int64)
    # Closed: every edge in two faces. Consistently oriented: in opposite directions.
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    _, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    if np.any(counts == 1):
        boundary = int(np.count_nonzero(counts == 1))
        return [f"{where}: the mesh is not closed ({boundary} boundary edges)"]
    if np.any(counts > 2):
        shared = int(np.count_nonzero(counts > 2))
        return [f"{where}: the mesh is not manifold ({shared} edges in more than two faces)"]
    if len(np.unique(directed, axis=0)) != len(directed):
        return [f"{where}: the faces are not consistently oriented"]
    volume = mesh_volume(np.asarray(model.vertices, dtype=np.float64), faces)
    if volume <= 0:
        return [
            f"{where}: the faces point inward (signed volume {volume:.3f} m^3): flip their winding"
        ]
    tolerance = PLACEMENT_EDGES * mean_edge_length(model.vertices, mesh_edges(model.faces))
    depth = signed_distances(model.joints, model.vertices, faces)  # > 0 inside
    outside = np.flatnonzero(depth < -tolerance)
    if len(outside):
        names = ", ".join(f"{JOINT_NAMES[j]} {100 * -depth[j]:.1f} cm" for j in outside)
        return [f"{where}: joints outside the mesh: {names}"]
    return []


def placement_problems(
    model, where: Path, cameras: Sequence, masks: Sequence, frame: int
) -> list[str]:
    """Whether a supplied model is registered to the first frame's silhouettes.

    More than :data:`MAX_OUTSIDE` of its vertices outside some silhouette is an error
    that says by how much the model is off: the largest shift, over the views, between
    the centre of its projection and the silhouette's (converted to metres at the
    model's depth), and whether its mirror image (left and right swapped about its
    centre) fits better.

    Parameters
    ----------
    model : perfcap.dataset.ReferenceModel
    where : Path
        The mesh file, named in the message.
    cameras : sequence of Camera
    masks : sequence of (H, W) bool
        The first frame's silhouettes, one per camera.
    frame : int
        The first frame, named in the message.

    Returns
    -------
    list of str
    """
    from perfcap.model import mean_edge_length, mesh_edges
    from perfcap.recovery import outside_fraction
    from perfcap.silhouette import distance_fields
    from perfcap.skeleton import JOINT_NAMES

    fields = distance_fields(list(cameras), list(masks))
    tolerance = PLACEMENT_EDGES * mean_edge_length(model.vertices, mesh_edges(model.faces))
    outside = outside_fraction(fields, model.vertices, tolerance)
    if outside <= MAX_OUTSIDE:
        return []
    shift, view = 0.0, ""
    for cam, mask in zip(cameras, masks, strict=True):
        v, u = np.nonzero(mask)
        pixels, depth = cam.project(model.vertices)
        if len(u) == 0 or not np.all(depth > 0):
            continue
        focal = float(np.sqrt(abs(np.linalg.det(cam.K[:2, :2]))))
        offset = np.linalg.norm(pixels.mean(axis=0) - [u.mean(), v.mean()])
        metres = float(offset * np.median(depth) / focal)
        if metres > shift:
            shift, view = metres, cam.name
    message = (
        f"{where}: {100 * outside:.0f}% of the model's vertices project outside the "
        f"frame-{frame} silhouettes; its projection is {100 * shift:.0f} cm off the "
        f"silhouette in {view}"
    )
    left, right = JOINT_NAMES.index("shoulder_l"), JOINT_NAMES.index("shoulder_r")
    across = model.joints[left] - model.joints[right]
    normal = across / max(np.linalg.norm(across), 1e-12)
    centre = model.vertices.mean(axis=0)
    mirrored = model.vertices - 2.0 * ((model.vertices - centre) @ normal)[:, None] * normal
    mirror_outside = outside_fraction(fields, mirrored, tolerance)
    if mirror_outside < 0.5 * outside:
        message += (
            f"; its mirror image fits better ({100 * mirror_outside:.0f}% outside): "
            "mirrored left-right?"
        )
    return [message]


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
            f"missing   {len(report.missing)} silhouette(s) missing or unreadable, skipped as "
            "missing views "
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
