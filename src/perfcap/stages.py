"""One function per workflow stage: read inputs, call the library, write outputs.

The Snakemake scripts and the ``perfcap`` command both call these, so a stage run by
hand does exactly what the workflow does. Parameters arrive as the effective config
section of the dataset (see :func:`perfcap.config.stage_params`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import time
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from perfcap.dataset import MISSING_VIEWS, Dataset, frame_name, open_dataset
from perfcap.errors import InputError

logger = logging.getLogger("perfcap")

PathLike = str | os.PathLike


def open_spec(spec: dict, holdout: bool = False) -> Dataset:
    """Open a dataset from ``{"path", "format", "frames", "holdout", "up", "fps",
    "missing_views"}``.

    All but ``path`` may be absent: ``missing_views`` (``error`` or ``skip``, see
    :func:`frame_masks`), ``holdout`` (camera names, ``evaluate.holdout_views``),
    ``up`` and ``fps`` (a ``vlasic`` dataset's, see :func:`perfcap.dataset.open_dataset`).
    The held-out views are left out of the dataset's cameras, so that no fitting stage
    sees them, unless ``holdout`` is True (evaluation, plots).
    """
    frames = tuple(spec["frames"]) if spec.get("frames") else None
    dataset = open_dataset(
        spec["path"],
        format=spec.get("format", "native"),
        frames=frames,
        up=spec.get("up"),
        fps=spec.get("fps"),
        video=spec.get("video"),
    )
    # The config's policy wins over the dataset's own (dataset.json, "error" by default).
    policy = spec.get("missing_views")
    if policy is not None:
        if policy not in MISSING_VIEWS:
            raise InputError(
                f"missing_views must be one of {', '.join(MISSING_VIEWS)}, got {policy!r}"
            )
        dataset.missing_views = policy
    views = spec.get("holdout") or []
    if views:
        fitting = dataset.without_views(views, "evaluate.holdout_views")
        if not holdout:
            return fitting
    return dataset


def run_model(spec: dict, params: dict, out: PathLike, model_dir: PathLike | None = None) -> None:
    """Stage ``model``: prepare the reference model for tracking.

    ``model_dir`` is a registered model folder (stage ``register``), given by the
    workflow for a dataset without a ``model/`` of its own.
    """
    from perfcap.model import model_from_dataset, save_model

    start = time.perf_counter()
    model = model_from_dataset(open_spec(spec), model_dir=model_dir, **params)
    save_model(out, model)
    logger.info(
        "model: %d vertices, %d patches, mean edge %.1f mm in %.2f s",
        model.n_vertices,
        model.n_patches,
        1000 * model.mean_edge,
        time.perf_counter() - start,
    )


def frame_masks(dataset: Dataset, frame: int) -> list[np.ndarray | None]:
    """Silhouettes of a frame in camera order, under the dataset's missing-view policy.

    With ``dataset.missing_views == "error"`` a missing or unreadable silhouette raises
    :class:`InputError` naming the file; with ``"skip"`` it is ``None`` (a missing view:
    the hull is carved and the fit made with the others) and a warning names it.
    """
    dataset.check_frame(frame)
    masks: list[np.ndarray | None] = []
    for cam in dataset.cameras:
        try:
            masks.append(dataset.silhouette(cam.name, frame))
        except InputError as exc:
            if dataset.missing_views != "skip":
                raise
            logger.warning("frame %d: view %s skipped: %s", frame, cam.name, exc)
            masks.append(None)
    return masks


def frame_views(spec: dict, frame: int) -> tuple[Dataset, list[np.ndarray | None]]:
    """The fitting views of a frame: the dataset opened from ``spec`` and its masks."""
    dataset = open_spec(spec)
    return dataset, frame_masks(dataset, frame)


def views_used(dataset: Dataset, masks: Sequence) -> list[str]:
    """Names of the views whose silhouette a frame has (``masks`` from :func:`frame_masks`)."""
    return [cam.name for cam, mask in zip(dataset.cameras, masks, strict=True) if mask is not None]


def _video_dataset(spec: dict):
    """A ``video`` dataset with every view (held-out ones get silhouettes too)."""
    dataset = open_spec(spec, holdout=True)
    if dataset.format != "video":
        raise InputError(
            f"{spec['path']}: the silhouettes stage is for video datasets (format: video), "
            f"this one is {dataset.format}"
        )
    return dataset


def run_background(spec: dict, params: dict, out: PathLike) -> None:
    """Stage ``background``: learn every camera's empty scene from its plate (one NPZ)."""
    from perfcap.io import save_npz
    from perfcap.segment import learn_background

    dataset = _video_dataset(spec)
    arrays = {}
    for camera in dataset.cameras:
        start = time.perf_counter()
        plate = dataset.plate(camera.name)
        model = learn_background(
            plate.frames(limit=params["plate_frames"]), params["noise_floor"], params["jitter_px"]
        )
        # float16 keeps 0.1 grey levels and loads at once (no deflate) in each frame's job.
        arrays.update({k: v.astype(np.float16) for k, v in model.to_arrays(camera.name).items()})
        logger.info(
            "background %s: %s, %d of %d frames in %.2f s",
            camera.name,
            plate.path,
            min(plate.count, params["plate_frames"]),
            plate.count,
            time.perf_counter() - start,
        )
    save_npz(out, arrays, compress=False)


def run_silhouettes(
    spec: dict, frame: int, params: dict, background: PathLike, out: PathLike
) -> dict:
    """Stage ``silhouettes``: one frame's silhouettes of a video dataset.

    Writes ``<silhouettes>/<camera>/<frame>.png`` for every camera, then ``out`` (JSON:
    per view what the clean-up and the agreement step did), last, so that an interrupted
    job leaves no record and reruns.
    """
    from perfcap.dataset import write_silhouette
    from perfcap.io import load_npz, write_json
    from perfcap.segment import BackgroundModel, segment_views

    dataset = _video_dataset(spec)
    names = [c.name for c in dataset.cameras]
    arrays = load_npz(background, required=tuple(f"{n}.mean" for n in names))
    models = [BackgroundModel.from_arrays(arrays, n) for n in names]
    start = time.perf_counter()
    images = [dataset.image(n, frame) for n in names]
    read = time.perf_counter()
    held_out = set(spec.get("holdout") or [])
    masks, stats = segment_views(
        dataset.cameras, images, models, params, [n not in held_out for n in names]
    )
    done = time.perf_counter()
    for name, mask in zip(names, masks, strict=True):
        write_silhouette(dataset.silhouette_path(name, frame), mask)
    record = {"frame": int(frame), "views": dict(zip(names, stats, strict=True))}
    write_json(out, record)
    absent = [n for n, s in zip(names, stats, strict=True) if not s["subject"]]
    logger.info(
        "silhouettes frame %d: %d views, read %.3f s, segmented %.3f s (%.3f s per view)%s",
        frame,
        len(names),
        read - start,
        done - read,
        (done - start) / len(names),
        f"; no subject in {', '.join(absent)}" if absent else "",
    )
    return record


def run_silhouettes_plot(spec: dict, frame: int, out: PathLike) -> None:
    """Figure of one frame's silhouettes outlined on every view (the report's)."""
    from perfcap.io import read_json
    from perfcap.plots import plot_silhouettes

    dataset = _video_dataset(spec)
    record = read_json(Path(dataset.silhouette_root) / f"{frame_name(frame)}.json")
    names = [c.name for c in dataset.cameras]
    notes = []
    for name in names:
        view = record.get("views", {}).get(name, {})
        notes.append(
            f"{100 * view.get('foreground', 0.0):.1f} % fg, "
            f"{view.get('removed_blobs', 0)} blob(s) out, "
            f"{view.get('filled_pixels', 0)} px in"
        )
    plot_silhouettes(
        [dataset.image(n, frame) for n in names],
        [dataset.silhouette(n, frame) for n in names],
        out,
        names,
        notes,
        title=f"{dataset.name}, frame {frame}: silhouettes",
        columns=2 if len(names) <= 4 else 4,
    )


def run_hull(spec: dict, frame: int, params: dict, out: PathLike) -> None:
    """Stage ``hull``: carve one frame's visual hull and write it as PLY."""
    run_hulls(spec, [frame], params, [out])


def run_hulls(spec: dict, frames: Sequence[int], params: dict, outs: Sequence[PathLike]) -> None:
    """Workflow job ``hull``: carve each frame of a block and write its hull as PLY.

    One process for the block: the start and the imports cost more than a frame's
    carving. Each hull is written as soon as it is carved, and is that of
    :func:`run_hull` for the frame.
    """
    from perfcap.hull import carve_hull, write_hull

    if len(frames) != len(outs):
        raise InputError(f"hull: {len(frames)} frames but {len(outs)} outputs")
    dataset = open_spec(spec)
    options = dict(params)
    if options.get("box") is not None:
        options["box"] = np.asarray(options["box"], dtype=np.float64)
    for frame, out in zip(frames, outs, strict=True):
        masks = frame_masks(dataset, frame)
        result = carve_hull(dataset.cameras, masks, frame=frame, **options)
        write_hull(out, result)
        used = views_used(dataset, masks)
        missing = [c.name for c in dataset.cameras if c.name not in used]
        logger.info(
            "hull frame %d: %d vertices%s%s in %.2f s",
            frame,
            len(result.vertices),
            " (empty)" if result.empty else "",
            f", missing views {', '.join(missing)}" if missing else "",
            result.stats.get("seconds_total", float("nan")),
        )


def register_options(params: dict):
    """:class:`perfcap.register.RegisterOptions` from the config's ``register`` section."""
    from perfcap.register import RegisterOptions

    values = {k: v for k, v in params.items() if k != "frame"}
    if "pitches" in values:
        values["pitches"] = tuple(float(p) for p in values["pitches"])
    return RegisterOptions(**values)


def later_observations(dataset: Dataset, hulls: dict, seed: int, consistent: bool = False) -> list:
    """The later frames whose poses refine the registered shape, observed
    (:func:`perfcap.register.observe`), in frame order.

    Parameters
    ----------
    dataset : Dataset
    hulls : dict of int to path-like
        Each later frame's hull.
    seed : int
        Seed of the hull subsample.
    consistent : bool
        As :func:`perfcap.register.observe`'s.

    Returns
    -------
    list of Observation
        Up to the first frame that cannot be observed (fewer than 3 views see the
        subject, a hull too small for a person): the frames after it are not used, and a
        log line says so. A missing or corrupt hull is an error naming the file.
    """
    from perfcap.hull import read_hull
    from perfcap.register import observe

    out = []
    for k, path in sorted(hulls.items()):
        h = read_hull(path)
        masks = frame_masks(dataset, k)
        try:
            out.append(
                observe(
                    dataset.cameras,
                    masks,
                    h.vertices,
                    h.faces,
                    h.normals,
                    dataset.up,
                    h.voxel_size,
                    k,
                    seed,
                    consistent,
                )
            )
        except InputError as err:
            logger.info("register: the shape is fitted to the frames before %d (%s)", k, err)
            break
    return out


def run_register(
    spec: dict,
    frame: int,
    hull: PathLike,
    params: dict,
    out_dir: PathLike,
    figure: PathLike | None = None,
    first_frame: int | None = None,
    first_hull: PathLike | None = None,
    later_hulls: dict | None = None,
) -> dict:
    """Stage ``register``: fit the built-in body to one frame and write a model folder.

    Parameters
    ----------
    spec : dict
        Dataset.
    frame : int
        The registered frame (its hull and silhouettes are read).
    hull : path-like
        ``hull/<frame>.ply``.
    params : dict
        The ``register`` section.
    out_dir : path-like
        The model folder to write: ``mesh.ply``, ``skeleton.json``, ``skinning.npz``
        (the model layout of docs/conventions.md, "Dataset layout"), ``register.json``
        (fitted shape and pose, overlap per view, candidates, seconds) and
        ``subject.npz`` (the subject in the shape space's rest pose: ``rest_vertices``,
        ``rest_joints``, and the frame's pose ``local_rotations``, ``root_translation``).
    figure : path-like, optional
        Overlay of the registered model on every view (PNG).
    first_frame : int, optional
        When ``frame`` is not the first frame: the first frame, onto which the
        registered subject is then posed (the model is in the first frame's pose).
    first_hull : path-like, optional
        The first frame's hull.
    later_hulls : dict of int to path-like, optional
        Hulls of the frames after ``frame`` whose poses refine the shape
        (:func:`perfcap.register.later_frames`, :func:`perfcap.register.fit_over_frames`).
        A frame that cannot be observed (too few views see the subject) ends them.

    Returns
    -------
    dict
        The content of ``register.json``.
    """
    from perfcap.dataset import write_model
    from perfcap.hull import read_hull
    from perfcap.io import save_npz, write_json
    from perfcap.register import register_frame, repose

    dataset = open_spec(spec)
    options = register_options(params)
    later = []
    if options.shape:
        # Only a refinement over the frames uses the later frames' consistent fields.
        consistent = options.consistent_silhouettes and options.refine_frames
        later = later_observations(dataset, later_hulls or {}, options.seed, consistent)
    masks = frame_masks(dataset, frame)
    h = read_hull(hull)
    reg = register_frame(
        dataset.cameras,
        masks,
        h.vertices,
        h.faces,
        h.normals,
        dataset.up,
        h.voxel_size,
        frame,
        options,
        later,
    )
    registered_at = frame
    if first_frame is not None:
        frame = first_frame
        masks = frame_masks(dataset, frame)
        h = read_hull(first_hull)
        reg = repose(
            reg,
            dataset.cameras,
            masks,
            h.vertices,
            h.faces,
            h.normals,
            dataset.up,
            h.voxel_size,
            frame,
            options,
        )
    out_dir = Path(out_dir)
    write_model(out_dir, reg.vertices, reg.faces, reg.joints, reg.weights)
    save_npz(
        out_dir / "subject.npz",
        {
            "rest_vertices": reg.rest_vertices.astype(np.float32),
            "rest_joints": reg.rest_joints.astype(np.float32),
            "local_rotations": reg.state.local_rotations.astype(np.float32),
            "root_translation": reg.state.root_translation.astype(np.float32),
        },
    )
    info = {
        "frame": int(frame),
        "shape_frame": int(registered_at),
        "shape_frames": [int(k) for k in reg.shape_frames],
        "shape": reg.shape.to_dict() if reg.shape is not None else None,
        "overlap_pct": reg.overlap,
        "mean_overlap_pct": reg.mean_overlap,
        "search_score": reg.score,
        "candidates": reg.candidates,
        "seconds": reg.seconds,
        "views": [c.name for c in dataset.cameras if c.name in reg.overlap],
    }
    write_json(out_dir / "register.json", info)
    if figure is not None:
        from perfcap import plots
        from perfcap.render import render_silhouette

        rendered = [
            None if m is None else render_silhouette(c, reg.vertices, reg.faces)
            for c, m in zip(dataset.cameras, masks, strict=True)
        ]
        plots.plot_overlays(
            masks,
            rendered,
            figure,
            [c.name for c in dataset.cameras],
            title=f"{dataset.name}, frame {frame}: registered model vs silhouettes",
        )
    logger.info(
        "register frame %d: stature %.3f m, mean overlap %.2f%% in %.1f s (%s)",
        frame,
        reg.shape.stature if reg.shape is not None else float("nan"),
        reg.mean_overlap,
        sum(reg.seconds.values()),
        ", ".join(f"{k} {v:.1f} s" for k, v in reg.seconds.items()),
    )
    return info


def run_partition(
    hull: PathLike,
    model: PathLike,
    previous: PathLike,
    before_previous: PathLike | None,
    frame: int,
    params: dict,
    out: PathLike,
    dataset: dict | None = None,
    loaded=None,
    inputs: FrameInputs | None = None,
    patches=None,
) -> None:
    """Stage ``partition``: classify one frame's hull points by body part.

    Parameters
    ----------
    hull : path-like
        ``hull/<frame>.ply``.
    model : path-like
        ``model.npz``.
    previous : path-like
        ``fit/<frame-1>.npz``, whose vertices train the classifier.
    before_previous : path-like or None
        ``fit/<frame-2>.npz``, for the per-vertex motion allowance of the distance
        criterion; None at the first tracked frame, whose allowance is 0 (the reference
        pose is that frame's; a limb that moved is kept by the support test).
    frame : int
    params : dict
        The ``partition`` section.
    out : path-like
        ``targets/<frame>.npz``.
    dataset : dict, optional
        Dataset spec: with it, hull points that some view sees where the previous fit
        explains nothing are never distance outliers (``partition.support``).
    loaded : perfcap.model.TrackingModel, optional
        ``model`` if already read (a track job over a block of frames reads it once).
    inputs : FrameInputs, optional
        The frame's views and hull if already read (:func:`read_frame_inputs`).
    patches : perfcap.track.PatchModel, optional
        The model's patch model if already made: its winding is the fit's (the same
        faces), not computed again.
    """
    from perfcap.fit import load_fit
    from perfcap.hull import read_hull
    from perfcap.model import load_model
    from perfcap.partition import (
        frame_options,
        observed_motion,
        partition_frame,
        save_targets,
        support_margin,
        unexplained_support,
    )

    tm = load_model(model) if loaded is None else loaded
    # The tracker's own surfaces (not their refinement toward the silhouettes): the
    # partition follows what the patches can reach.
    prev = load_fit(previous, tm.n_vertices)["tracked_vertices"]
    older = None
    if before_previous is not None:
        older = load_fit(before_previous, tm.n_vertices)["tracked_vertices"]
    motion = observed_motion(prev, older)
    h = inputs.hull if inputs is not None and inputs.hull is not None else read_hull(hull)
    supported = None
    margin = support_margin(params, tm.mean_edge)
    if dataset is not None and margin is not None:
        have = inputs is not None and inputs.views is not None
        ds, masks = inputs.views if have else frame_views(dataset, frame)
        sign = patches.winding if patches is not None else None
        supported = unexplained_support(h.vertices, ds.cameras, masks, prev, tm.faces, margin, sign)
    targets = partition_frame(
        h.vertices,
        h.normals,
        prev,
        tm.labels,
        mean_edge=tm.mean_edge,
        motion=motion,
        frame=frame,
        supported=supported,
        **frame_options(params, motion),
    )
    save_targets(out, targets)
    groups = np.bincount(targets["group"], minlength=3)
    logger.info(
        "partition frame %d: %d points, %d on bones, %d near joints, %d outliers, %d kept",
        frame,
        len(targets["points"]),
        groups[0],
        groups[1],
        groups[2],
        int(targets["keep"].sum()),
    )


def write_reference_targets(model: PathLike, out: PathLike) -> None:
    """The first frame's targets: the model's own vertices, each on its part's bone.

    The first frame has no partition (its fit is the model); the workflow's per-frame
    job still writes a targets file for it, so that every frame has the same outputs.
    """
    from perfcap.hull import vertex_normals
    from perfcap.model import load_model
    from perfcap.partition import save_targets

    tm = load_model(model)
    n = tm.n_vertices
    save_targets(
        out,
        {
            "points": tm.vertices,
            "normals": vertex_normals(tm.vertices, tm.faces),
            "part": np.asarray(tm.labels, dtype=np.int64),
            "prob": np.ones(n),
            "group": np.zeros(n, dtype=np.int64),
            "keep": np.ones(n, dtype=bool),
        },
    )


@dataclass(frozen=True)
class FrameInputs:
    """What a frame's partition and fit read that no fit changes, read ahead of them.

    Attributes
    ----------
    views : (Dataset, masks) or None
        :func:`frame_views` of the frame (None without a dataset spec).
    fields : list of perfcap.silhouette.DistanceField or None
        The views' distance fields, when the fit uses them (:func:`needs_fields`).
    hull : perfcap.hull.HullResult or None
        The frame's hull.
    refine_fields : list of perfcap.silhouette.DistanceField or None
        Those the output surface is refined toward
        (:func:`perfcap.track.refinement_fields`).
    """

    views: tuple | None
    fields: list | None
    hull: object | None
    refine_fields: list | None


def needs_fields(opts) -> bool:
    """Whether a fit with :class:`perfcap.track.TrackOptions` ``opts`` reads the
    silhouettes' distance fields (the silhouette term, the refinement of the surface, or
    the recovery of a lost frame)."""
    patches = opts.method == "huang2013"
    return bool(opts.recover or (patches and (opts.lambda_s > 0 or opts.refine_iterations > 0)))


def read_frame_inputs(
    dataset: dict | None, frame: int, hull: PathLike | None, track: dict
) -> FrameInputs:
    """Read a tracked frame's views and hull, and make its distance fields.

    None of it depends on an earlier fit, so a track job reads the next frame's while it
    fits this one (:func:`run_chain`). Parameters as :func:`run_frame`.
    """
    from perfcap.hull import read_hull
    from perfcap.track import TrackOptions, refinement_fields

    opts = TrackOptions(**track)
    views = frame_views(dataset, frame) if dataset is not None else None
    fields = None
    if views is not None and needs_fields(opts):
        from perfcap.silhouette import distance_fields

        fields = distance_fields(views[0].cameras, views[1])
    h = read_hull(hull) if hull is not None else None
    refine = refinement_fields(views[0].cameras, views[1], h, fields, opts) if fields else fields
    return FrameInputs(views, fields, h, refine)


def run_frame(
    model: PathLike,
    frame: int,
    partition: dict,
    track: dict,
    out_targets: PathLike,
    out_npz: PathLike,
    out_ply: PathLike,
    previous: PathLike | None = None,
    hull: PathLike | None = None,
    before_previous: PathLike | None = None,
    dataset: dict | None = None,
    register: dict | None = None,
    loaded=None,
    patches=None,
    inputs: FrameInputs | None = None,
) -> str:
    """One frame's partition and fit, in one process.

    Every frame waits for the previous frame's fit, so the two stages are one job: a
    process start and the imports are paid once per frame, not twice (the ``perfcap
    partition`` and ``perfcap track`` commands still run them apart). The targets are
    written first, then the fit. Parameters as :func:`run_partition` and
    :func:`run_track` (``loaded`` and ``patches``: the model and its patch model if
    already made; ``inputs``: :func:`read_frame_inputs` of the frame if already read);
    the first frame (no ``previous``) writes the model's own vertices as its targets
    (:func:`write_reference_targets`).

    Returns
    -------
    str
        The fit's status.
    """
    start = time.perf_counter()
    if previous is None:
        write_reference_targets(model, out_targets)
        inputs = FrameInputs(None, None, None, None)
    else:
        # Both stages read the frame's silhouettes and hull: once.
        if inputs is None:
            inputs = read_frame_inputs(dataset, frame, hull, track)
        run_partition(
            hull,
            model,
            previous,
            before_previous,
            frame,
            partition,
            out_targets,
            dataset,
            loaded=loaded,
            inputs=inputs,
            patches=patches,
        )
    parted = time.perf_counter()
    status = run_track(
        model,
        frame,
        track,
        out_npz,
        out_ply,
        previous=previous,
        targets=out_targets if previous is not None else None,
        hull=hull,
        before_previous=before_previous,
        dataset=dataset,
        register=register,
        loaded=loaded,
        patches=patches,
        inputs=inputs,
    )
    logger.info(
        "frame %d: partition %.2f s, track %.2f s",
        frame,
        parted - start,
        time.perf_counter() - parted,
    )
    return status


def run_chain(
    model: PathLike,
    frames: Sequence[int],
    partition: dict,
    track: dict,
    out_targets: Sequence[PathLike],
    out_npz: Sequence[PathLike],
    out_ply: Sequence[PathLike],
    out_timing: PathLike,
    hulls: Sequence[PathLike],
    previous: PathLike | None = None,
    before_previous: PathLike | None = None,
    dataset: dict | None = None,
    register: dict | None = None,
    journal: PathLike | None = None,
) -> list[str]:
    """Workflow job ``track``: a block of consecutive frames, each as :func:`run_frame`.

    Every frame starts from the fit written just before it, so the files and figures are
    those of one job per frame; the process start and the imports are paid once per block
    (about 0.5 s a frame on the chain, which every later frame waits for).

    Parameters
    ----------
    model : path-like
        The prepared model.
    frames : sequence of int
        The block's frames, in order.
    partition, track, dataset, register : dict
        As :func:`run_frame`.
    out_targets, out_npz, out_ply : sequence of path-like
        Each frame's partition, fit and mesh (one per frame).
    out_timing : path-like
        A TSV of each frame's ``frame``, ``status`` and ``seconds`` (its partition and fit).
    hulls : sequence of path-like
        The hull of each frame that has a previous fit (all frames but a first frame
        without ``previous``, which is the reference: its fit is the model).
    previous, before_previous : path-like, optional
        The fits of the two frames before the block.
    journal : path-like, optional
        A folder where each finished frame is kept (hard links) until the block ends: a
        rerun of an interrupted block takes back the frames whose inputs and parameters
        are unchanged instead of fitting them again.

    Returns
    -------
    list of str
        Each frame's fit status.
    """
    n = len(frames)
    hulls = list(hulls) if previous is not None else [None, *hulls]
    if not (len(out_targets) == len(out_npz) == len(out_ply) == len(hulls) == n):
        raise InputError(
            f"track frames {frames[0]}-{frames[-1]}: {n} frames but {len(hulls)} hulls and "
            f"{len(out_npz)} outputs"
        )
    from perfcap.model import load_model
    from perfcap.track import patch_model

    # Read once for the block: the same model (and patch model) for every frame.
    loaded = load_model(model)
    patches = patch_model(loaded) if track["method"] != "articulated_icp" else None
    if journal is not None:
        # The same model for every frame of the block: its digest once.
        digest = hashlib.sha256(Path(model).read_bytes()).hexdigest()
        settings = (digest, partition, track, dataset, register)
    rows, statuses = [], []
    # The next frame's silhouettes, distance fields and hull are read on a second thread
    # while this frame is fitted (image decoding and distance transforms release the
    # GIL): the chain is the workflow's critical path, and the job has a core to spare.
    with ThreadPoolExecutor(max_workers=1) as reader:

        def read_ahead(i: int) -> Future | None:
            if i >= n or (i == 0 and previous is None):
                return None  # past the block, or the reference frame (nothing to read)
            return reader.submit(read_frame_inputs, dataset, frames[i], hulls[i], track)

        pending = read_ahead(0)
        for i, frame in enumerate(frames):
            current, pending = pending, read_ahead(i + 1)
            outputs = (out_targets[i], out_npz[i], out_ply[i])
            start = time.perf_counter()
            key = None
            if journal is not None:
                key = _journal_key(frame, (previous, before_previous, hulls[i]), settings)
            if key is not None and _restore(journal, frame, key, outputs):
                from perfcap.fit import load_fit

                status = str(load_fit(out_npz[i])["status"])
                logger.info("frame %d: taken back from the interrupted run (%s)", frame, journal)
            else:
                status = run_frame(
                    model,
                    frame,
                    partition,
                    track,
                    *outputs,
                    previous=previous,
                    hull=hulls[i],
                    before_previous=before_previous,
                    dataset=dataset,
                    register=register,
                    loaded=loaded,
                    patches=patches,
                    inputs=current.result() if current is not None else None,
                )
                if key is not None:
                    _keep(journal, frame, key, outputs)
            rows.append(f"{frame}\t{status}\t{time.perf_counter() - start:.4f}")
            statuses.append(status)
            before_previous, previous = previous, out_npz[i]
    from perfcap.io import atomic_output

    with atomic_output(out_timing) as tmp:
        tmp.write_text("frame\tstatus\tseconds\n" + "\n".join(rows) + "\n")
    if journal is not None:
        import shutil

        shutil.rmtree(journal, ignore_errors=True)
        with contextlib.suppress(OSError):
            Path(journal).parent.rmdir()  # the last block's journal: no folder left
    return statuses


def _journal_key(frame: int, files: Sequence[PathLike | None], settings: tuple) -> str:
    """SHA-256 of a frame's input files and the block's settings (the model's digest and
    the parameters): a kept frame is taken back only if nothing it was made from changed."""
    digest = hashlib.sha256(json.dumps([frame, settings], sort_keys=True, default=str).encode())
    for path in files:
        digest.update(b"-" if path is None else Path(path).read_bytes())
    return digest.hexdigest()


def _link_or_copy(source: PathLike, target: PathLike) -> None:
    """Hard-link ``source`` to ``target`` (a copy where the file system has no links)."""
    import shutil

    try:
        os.link(source, target)
    except OSError:
        shutil.copyfile(source, target)


def _keep(journal: PathLike, frame: int, key: str, outputs: Sequence[PathLike]) -> None:
    """Hard-link a finished frame's files into the journal."""
    import shutil

    folder = Path(journal) / frame_name(frame)
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    for i, path in enumerate(outputs):
        _link_or_copy(path, folder / f"{i}{Path(path).suffix}")
    # Written last: a frame without it was not kept whole.
    (folder / "key").write_text(key)


def _restore(journal: PathLike, frame: int, key: str, outputs: Sequence[PathLike]) -> bool:
    """Put a kept frame's files back in place if its key matches; False otherwise."""
    folder = Path(journal) / frame_name(frame)
    try:
        if (folder / "key").read_text() != key:
            return False
    except OSError:
        return False
    for i, path in enumerate(outputs):
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).unlink(missing_ok=True)
        _link_or_copy(folder / f"{i}{Path(path).suffix}", path)
        # Newer than the inputs, as a file made now would be (Snakemake compares times).
        os.utime(path)
    return True


def _fit_targets(method: str, targets: PathLike | None, hull):
    """The fit's targets: the partition's (``huang2013``), else every hull point
    (``hull``: a path, or the :class:`perfcap.hull.HullResult` already read); and the
    share of hull points the partition rejected as beyond the frame's motion
    (:func:`perfcap.partition.rejected_share`, 0 without a partition)."""
    from perfcap.track import partitioned_targets, unrestricted_targets

    if method == "huang2013":
        from perfcap.partition import load_targets, rejected_share

        partition = load_targets(targets)
        return partitioned_targets(partition), rejected_share(partition)
    from perfcap.hull import HullResult, read_hull

    h = hull if isinstance(hull, HullResult) else read_hull(hull)
    return unrestricted_targets(h.vertices, h.normals), 0.0


def track_articulated(tm, prev: dict, targets, opts):
    """One frame of the skeleton-only baseline, returned like the patch tracker's result.

    ``prev`` holds the previous fit's ``local_rotations`` and ``root_translation`` (the
    articulated state); without them the fit starts from the rest pose.
    """
    from types import SimpleNamespace

    from perfcap.articulated import ArticulatedState, fit_articulated, rest_articulated_state
    from perfcap.fit import patch_transforms
    from perfcap.skeleton import N_JOINTS
    from perfcap.track import TrackState

    if "local_rotations" in prev:
        init = ArticulatedState(prev["local_rotations"], prev["root_translation"])
    else:
        init = rest_articulated_state()
    weights = tm.skin_weights
    if weights is None:
        # A dataset with part labels only: rigid skinning to each vertex's part.
        weights = np.zeros((tm.n_vertices, N_JOINTS))
        weights[np.arange(tm.n_vertices), tm.labels] = 1.0
    fit = fit_articulated(
        tm.vertices,
        tm.faces,
        weights,
        tm.joints,
        targets.points,
        targets.normals,
        init,
        tm.mean_edge,
        normal_gate=opts.normal_gate,
        damping=opts.damping,
    )
    R, t = patch_transforms(tm.vertices, fit.vertices, tm.vertex_patch, tm.patch_centres)
    return SimpleNamespace(
        state=TrackState(R, t, fit.joints),
        vertices=fit.vertices,
        surface=fit.vertices,
        tracked_vertices=None,
        energy={"data": np.asarray(fit.energy), "total": np.asarray(fit.energy)},
        iterations=fit.iterations,
        seconds=fit.seconds,
        status=fit.status,
        timings={},
        extra={
            "local_rotations": np.asarray(fit.state.local_rotations, np.float32),
            "root_translation": np.asarray(fit.state.root_translation, np.float32),
        },
    )


def run_track(
    model: PathLike,
    frame: int,
    params: dict,
    out_npz: PathLike,
    out_ply: PathLike,
    previous: PathLike | None = None,
    targets: PathLike | None = None,
    hull: PathLike | None = None,
    before_previous: PathLike | None = None,
    dataset: dict | None = None,
    register: dict | None = None,
    loaded=None,
    patches=None,
    inputs: FrameInputs | None = None,
) -> str:
    """Stage ``track``: fit one frame from the previous fit; the first frame is the model.

    Parameters
    ----------
    model : path-like
        ``model.npz``.
    frame : int
    params : dict
        The ``track`` section.
    out_npz, out_ply : path-like
        ``fit/<frame>.npz`` and ``.ply``.
    previous : path-like, optional
        ``fit/<frame-1>.npz``; None for the first frame (the reference pose).
    targets : path-like, optional
        ``targets/<frame>.npz`` (``huang2013``).
    hull : path-like, optional
        ``hull/<frame>.ply`` (the methods without partition; the refinement's consistent
        silhouettes, ``track.consistent_silhouettes``; a recovery).
    before_previous : path-like, optional
        ``fit/<frame-2>.npz``: with it the patch tracker starts from a constant-velocity
        prediction (``track.velocity``).
    dataset : dict, optional
        Dataset spec (``path``, ``format``, ``frames``) whose silhouettes feed the
        silhouette term of ``huang2013`` (``track.lambda_s``); without it the term is off.
    register : dict, optional
        The ``register`` section, for the recovery of a lost frame (``track.recover``,
        which also needs ``hull`` and ``dataset``).
    loaded : perfcap.model.TrackingModel, optional
        ``model`` if already read.
    patches : perfcap.track.PatchModel, optional
        ``patch_model(loaded)`` if already made (it is the same for every frame).
    inputs : FrameInputs, optional
        The frame's views, distance fields and hull if already read
        (:func:`read_frame_inputs`); without them they are read here.

    Returns
    -------
    str
        The fit's status.
    """
    from perfcap.fit import load_fit, save_fit
    from perfcap.model import load_model
    from perfcap.recovery import CORRECTED
    from perfcap.track import TrackOptions, TrackState, patch_model, refine_output, track_frame

    tm = load_model(model) if loaded is None else loaded
    opts = TrackOptions(**params)
    Np = tm.n_patches
    if previous is None:
        save_fit(
            out_npz,
            out_ply,
            vertices=tm.vertices,
            faces=tm.faces,
            joints=tm.joints,
            patch_R=np.tile(np.eye(3), (Np, 1, 1)),
            patch_t=np.zeros((Np, 3)),
            energy={},
            iterations=0,
            status="reference",
            method=opts.method,
            frame=frame,
        )
        logger.info("track frame %d: the reference model (first frame)", frame)
        return "reference"
    prev = load_fit(previous, tm.n_vertices)
    if len(prev["patch_t"]) != Np:
        raise InputError(f"{previous}: has {len(prev['patch_t'])} patches, the model {Np}")
    if inputs is None:
        inputs = read_frame_inputs(dataset, frame, hull, params)
    tg, rejected = _fit_targets(
        opts.method, targets, inputs.hull if inputs.hull is not None else hull
    )
    ds, masks = inputs.views if inputs.views is not None else (None, None)
    fields = inputs.fields
    if opts.method == "articulated_icp":
        result = track_articulated(tm, prev, tg, opts)
    else:
        pm = patch_model(tm) if patches is None else patches
        prior = None
        if before_previous is not None and prev["status"] not in CORRECTED:
            older = load_fit(before_previous, tm.n_vertices)
            prior = TrackState(older["patch_R"], older["patch_t"], older["joints"])
        init = TrackState(prev["patch_R"], prev["patch_t"], prev["joints"], prior=prior)
        silhouettes = fields if opts.method == "huang2013" and opts.lambda_s > 0 else None
        result = track_frame(pm, tg, init, opts, silhouettes)
        if (opts.recover or opts.recover_limbs) and hull is not None and ds is not None:
            from perfcap.hull import read_hull
            from perfcap.recovery import recover_if_lost, recover_limbs

            options = register_options(register) if register is not None else None
            frame_hull = inputs.hull if inputs.hull is not None else read_hull(hull)
            if opts.recover:
                result = recover_if_lost(
                    tm,
                    result,
                    frame_hull,
                    ds.cameras,
                    masks,
                    ds.up,
                    fields,
                    frame,
                    prev["joints"],
                    options,
                    rejected,
                )
            if opts.recover_limbs:
                result = recover_limbs(
                    tm,
                    pm,
                    result,
                    tg,
                    frame_hull,
                    ds.cameras,
                    masks,
                    ds.up,
                    opts,
                    frame,
                    silhouettes,
                    options,
                )
        result = refine_output(result, pm, inputs.refine_fields, opts)
    extra = dict(getattr(result, "extra", None) or {})
    if result.tracked_vertices is not None:
        extra["tracked_vertices"] = np.asarray(result.tracked_vertices, np.float32)
    save_fit(
        out_npz,
        out_ply,
        vertices=result.vertices,
        faces=tm.faces,
        joints=result.state.joints,
        patch_R=result.state.R,
        patch_t=result.state.t,
        energy=result.energy,
        iterations=result.iterations,
        status=result.status,
        method=opts.method,
        frame=frame,
        extra=extra,
    )
    refined = result.timings.get("refine") if result.timings else None
    logger.info(
        "track frame %d: %s after %d iterations in %.2f s%s",
        frame,
        result.status,
        result.iterations,
        result.seconds,
        "" if refined is None else f", surface refined in {refined:.2f} s",
    )
    return result.status


def evaluate_frame(
    dataset: Dataset,
    frame: int,
    fit: dict,
    faces: np.ndarray,
    truth_mesh: tuple[np.ndarray, np.ndarray] | None = None,
    holdout: Sequence[str] = (),
    track_seconds: float = float("nan"),
) -> dict[str, float | int | str]:
    """Metrics of one fitted frame (docs/conventions.md, "Metrics").

    Parameters
    ----------
    dataset : Dataset
    frame : int
    fit : dict
        From :func:`perfcap.fit.load_fit`.
    faces : (F, 3) int
        Model topology.
    truth_mesh : (vertices, faces), optional
        The frame's ground-truth mesh if already read (else read here when it exists).
    holdout : sequence of str
        Views left out of the fit (``evaluate.holdout_views``): their overlap is
        ``holdout_overlap``, not part of ``overlap_pct``.
    track_seconds : float, optional
        Wall-clock seconds of the frame's track job (not stored in the fit, whose file
        is reproducible bit for bit); nan when unknown.

    Returns
    -------
    dict
        ``frame``, ``status``, ``iterations``, ``track_seconds``, ``views`` (how many
        views had a silhouette) and ``missing_views`` (the names of the others, space
        separated; empty when none), ``overlap_pct`` (mean over the fitted views with a
        silhouette), ``holdout_overlap`` (mean over the
        held-out ones, when any) and ``overlap_<camera>``, and when ground truth
        exists ``joint_mm``, ``surface_mm``, ``surface_p95_mm``; bone lengths
        ``bone_<part>_cm``.
    """
    from perfcap.evaluate import bone_lengths_by_part, joint_error, surface_error
    from perfcap.io import read_mesh
    from perfcap.render import overlap_error, render_silhouette
    from perfcap.skeleton import PART_NAMES

    row: dict[str, float | int | str] = {
        "frame": int(frame),
        "status": fit["status"],
        "iterations": int(fit["iterations"]),
        "track_seconds": float(track_seconds),
    }
    errors, held = [], []
    masks = frame_masks(dataset, frame)
    used = views_used(dataset, masks)
    row["views"] = len(used)
    row["missing_views"] = " ".join(c.name for c in dataset.cameras if c.name not in used)
    for cam, mask in zip(dataset.cameras, masks, strict=True):
        if mask is None:
            continue
        rendered = render_silhouette(cam, fit["vertices"], faces)
        row[f"overlap_{cam.name}"] = overlap_error(rendered, mask)
        (held if cam.name in holdout else errors).append(row[f"overlap_{cam.name}"])
    row["overlap_pct"] = float(np.nanmean(errors)) if errors else float("nan")
    if holdout:
        row["holdout_overlap"] = float(np.nanmean(held)) if held else float("nan")
    truth = dataset.groundtruth_joints()
    if truth is not None and frame in set(truth[0].tolist()):
        index = int(np.flatnonzero(truth[0] == frame)[0])
        row["joint_mm"] = 1000 * joint_error(fit["joints"], truth[1][index])
    mesh_path = dataset.groundtruth_mesh_path(frame)
    if truth_mesh is None and mesh_path is not None:
        truth_mesh = read_mesh(mesh_path)[:2]
    if truth_mesh is not None:
        tv, tf = truth_mesh
        mean, p95 = surface_error(fit["vertices"], tv, tf)
        row["surface_mm"], row["surface_p95_mm"] = 1000 * mean, 1000 * p95
    for part, length in bone_lengths_by_part(fit["joints"][None]).items():
        row[f"bone_{PART_NAMES[part]}_cm"] = 100 * float(length[0])
    return row


#: Hull points scored per frame by :func:`perfcap.evaluate.partition_quality`.
QUALITY_SAMPLE = 10_000


def run_evaluate_frame(
    spec: dict,
    frame: int,
    fit: PathLike,
    model: PathLike,
    out: PathLike,
    targets: PathLike | None = None,
    timing: PathLike | None = None,
):
    """Stage ``evaluate_frame``: one frame's metrics as a JSON object.

    ``timing`` is the table of seconds per frame of the frame's track job
    (:func:`run_chain`): its row becomes ``track_seconds``.

    With ``targets`` and ground-truth meshes with per-vertex parts, the partition's
    quality is added (``part_accuracy``, ``phantom_fraction``, ``phantom_recall``,
    ``true_dropped``; see :func:`perfcap.evaluate.partition_quality`), on at most
    :data:`QUALITY_SAMPLE` hull points drawn with the frame number as seed.
    """
    from perfcap.evaluate import partition_quality
    from perfcap.fit import load_fit
    from perfcap.io import read_mesh, write_json
    from perfcap.model import load_model
    from perfcap.partition import load_targets

    tm = load_model(model)
    dataset = open_spec(spec, holdout=True)
    mesh_path = dataset.groundtruth_mesh_path(frame)
    truth = read_mesh(mesh_path)[:2] if mesh_path is not None else None
    fitted = load_fit(fit, tm.n_vertices)
    held = tuple(spec.get("holdout") or ())
    seconds = frame_seconds(timing, frame) if timing is not None else float("nan")
    row = evaluate_frame(
        dataset, frame, fitted, tm.faces, truth, holdout=held, track_seconds=seconds
    )
    parts_path = dataset.root / "groundtruth" / "mesh_parts.npy"
    if targets is not None and truth is not None and parts_path.is_file():
        t = load_targets(targets)
        tv, tf = truth
        parts = np.load(parts_path, allow_pickle=False)
        # The four fractions need no more than a few thousand points (+-1% at 95%
        # confidence from 10,000); a fixed seed keeps the metrics reproducible.
        n = len(t["points"])
        pick = np.sort(np.random.default_rng(frame).choice(n, min(n, QUALITY_SAMPLE), False))
        row.update(
            partition_quality(t["points"][pick], t["part"][pick], t["group"][pick], tv, tf, parts)
        )
    write_json(out, row)
    logger.info("evaluate frame %d: overlap %.2f%%", frame, row["overlap_pct"])


def frame_seconds(path: PathLike, frame: int) -> float:
    """A frame's seconds (its partition and fit) from a track job's timing table."""
    import pandas as pd

    try:
        table = pd.read_csv(path, sep="\t")
        rows = table.loc[table["frame"] == frame, "seconds"]
    except (OSError, KeyError, ValueError, pd.errors.ParserError) as exc:
        raise InputError(f"{path}: unreadable timing table ({exc})") from None
    if len(rows) != 1:
        raise InputError(f"{path}: no timing of frame {frame}")
    return float(rows.iloc[0])


def stage_seconds(benchmark_files: list[PathLike]) -> dict[str, dict[str, float]]:
    """Seconds per job of each stage from Snakemake ``benchmark:`` TSV files.

    The stage is the folder under ``benchmarks/`` (``hull/000001-000005.tsv`` -> ``hull``)
    or the file stem for once-per-dataset stages (``model.tsv`` -> ``model``). A hull or
    track job is a block of frames (``workflow.hull_frames``, ``workflow.chain_frames``):
    its seconds are the block's.

    Returns
    -------
    dict of str to dict
        Per stage: ``jobs``, ``mean_s``, ``median_s``, ``max_s``, ``total_s``,
        ``max_rss_mb``.
    """
    import pandas as pd

    by_stage: dict[str, list[tuple[float, float]]] = {}
    for path in map(Path, benchmark_files):
        stage = path.parent.name if path.parent.name != "benchmarks" else path.stem
        table = pd.read_csv(path, sep="\t")
        rss = float(table["max_rss"].iloc[0]) if "max_rss" in table else float("nan")
        by_stage.setdefault(stage, []).append((float(table["s"].iloc[0]), rss))
    out = {}
    for stage, values in sorted(by_stage.items()):
        s = np.array([v[0] for v in values])
        out[stage] = {
            "jobs": len(s),
            "mean_s": float(s.mean()),
            "median_s": float(np.median(s)),
            "max_s": float(s.max()),
            "total_s": float(s.sum()),
            "max_rss_mb": float(np.nanmax([v[1] for v in values])),
        }
    return out


def run_summary(
    frame_files: list[PathLike],
    benchmark_files: list[PathLike],
    metrics_csv: PathLike,
    summary_json: PathLike,
) -> dict:
    """Stage ``evaluate``: the per-frame table and the sequence summary.

    ``summary.json`` holds, for every numeric metric, its ``mean``, ``median`` and
    ``max`` over the tracked frames (NaNs ignored; the reference frame's metrics apart,
    under ``reference``), the count of each fit status, how many frames
    were fitted with some view missing (``frames_with_missing_views``), and the seconds
    per stage from the benchmark files.
    """
    import pandas as pd

    from perfcap.io import atomic_output, read_json, write_json

    rows = [read_json(p) for p in frame_files]
    table = pd.DataFrame(rows).sort_values("frame")
    with atomic_output(metrics_csv) as tmp:
        table.to_csv(tmp, index=False, float_format="%.4f")
    summary: dict = {"frames": len(table), "metrics": {}, "status": {}}
    # The reference frame's fit is the model itself (its error against the data that
    # made the model is zero by construction): reported apart, not in the means.
    reference = table["status"] == "reference"
    tracked = table[~reference]
    numeric = [
        c
        for c in table.columns
        if c not in ("frame", "status") and pd.api.types.is_numeric_dtype(table[c])
    ]
    for column in numeric:
        values = tracked[column].to_numpy(dtype=float)
        if np.all(np.isnan(values)):
            continue
        summary["metrics"][column] = {
            "mean": float(np.nanmean(values)),
            "median": float(np.nanmedian(values)),
            "max": float(np.nanmax(values)),
        }
    if reference.any():
        row = table[reference].iloc[0]
        summary["reference"] = {
            "frame": int(row["frame"]),
            **{c: float(row[c]) for c in numeric if np.isfinite(float(row[c]))},
        }
    for status, count in table["status"].value_counts().items():
        summary["status"][str(status)] = int(count)
    if "missing_views" in table:
        skipped = table["missing_views"].fillna("").astype(str) != ""
        summary["frames_with_missing_views"] = int(skipped.sum())
    summary["seconds"] = stage_seconds(benchmark_files)
    write_json(summary_json, summary)
    return summary


def run_export(spec: dict, fits: list[PathLike], model: PathLike, out_dir: PathLike) -> dict:
    """Stage ``export``: BVH skeleton, joints CSV and the animated mesh sequence."""
    from perfcap.export import export_fits
    from perfcap.model import load_model

    dataset = open_spec(spec)
    tm = load_model(model)
    info = export_fits(list(fits), tm.faces, tm.joints, dataset.fps, dataset.up, out_dir)
    logger.info(
        "export: %d frames to %s (BVH re-import error mean %.1f mm, max %.1f mm: bone "
        "lengths of the fit vary, the BVH's do not)",
        info["frames"],
        out_dir,
        info["bvh_error_mm"]["mean"],
        info["bvh_error_mm"]["max"],
    )
    return info


def report_frames(frames: list[int], count: int = 3) -> list[int]:
    """Frames shown in pictures: ``count`` evenly spaced tracked frames (not the first)."""
    tracked = frames[1:] or frames
    index = np.unique(np.linspace(0, len(tracked) - 1, min(count, len(tracked))).round())
    return [tracked[int(i)] for i in index]


def run_sequence_plots(
    spec: dict,
    metrics_csv: PathLike,
    fits: list[PathLike],
    model: PathLike,
    outputs: dict[str, PathLike],
    animation_frames: int,
) -> None:
    """Stage ``plots``: error curves, bone lengths and the animation of a sequence.

    Parameters
    ----------
    spec : dict
        Dataset.
    metrics_csv : path-like
        The evaluation table.
    fits : list of path-like
        Every fit, in frame order.
    model : path-like
    outputs : dict
        Paths ``error_curves``, ``bone_lengths`` and ``animation``.
    animation_frames : int
        Most frames in the animation.
    """
    import pandas as pd

    from perfcap import plots
    from perfcap.fit import load_fit
    from perfcap.model import load_model

    dataset = open_spec(spec)
    tm = load_model(model)
    plots.plot_error_curves(
        pd.read_csv(metrics_csv), outputs["error_curves"], title=f"{dataset.name}: errors"
    )
    loaded = [load_fit(p, tm.n_vertices) for p in fits]
    joints = np.array([f["joints"] for f in loaded])
    truth = dataset.groundtruth_joints()
    truth_lengths = None
    if truth is not None:
        lengths = plots.bone_lengths_by_name(truth[1])
        truth_lengths = {k: float(np.mean(v)) for k, v in lengths.items()}
    plots.plot_bone_lengths(
        plots.bone_lengths_by_name(joints),
        outputs["bone_lengths"],
        truth=truth_lengths,
        title=f"{dataset.name}: bone lengths over {len(loaded)} frames",
    )
    plots.animate_sequence(
        np.array([f["vertices"] for f in loaded]),
        tm.faces,
        joints,
        outputs["animation"],
        fps=dataset.fps,
        up=dataset.up,
        frames=[f["frame"] for f in loaded],
        max_frames=animation_frames,
        title=dataset.name,
    )


def run_frame_plots(
    spec: dict, frame: int, fit: PathLike, model: PathLike, overlay: PathLike, mesh: PathLike
) -> None:
    """Stage ``frame_plots``: silhouette overlays of every view and the mesh picture."""
    from perfcap import plots
    from perfcap.fit import load_fit
    from perfcap.model import load_model
    from perfcap.render import render_silhouette

    dataset = open_spec(spec, holdout=True)
    held = set(spec.get("holdout") or ())
    tm = load_model(model)
    f = load_fit(fit, tm.n_vertices)
    masks = frame_masks(dataset, frame)
    rendered = [
        None if m is None else render_silhouette(c, f["vertices"], tm.faces)
        for c, m in zip(dataset.cameras, masks, strict=True)
    ]
    plots.plot_overlays(
        masks,
        rendered,
        overlay,
        [f"{c.name} (held out)" if c.name in held else c.name for c in dataset.cameras],
        title=f"{dataset.name}, frame {frame}: observed vs fitted silhouettes",
    )
    truth = dataset.groundtruth_joints()
    truth_joints = None
    if truth is not None and frame in set(truth[0].tolist()):
        truth_joints = truth[1][int(np.flatnonzero(truth[0] == frame)[0])]
    plots.plot_mesh_and_skeleton(
        f["vertices"],
        tm.faces,
        f["joints"],
        mesh,
        up=dataset.up,
        title=f"{dataset.name}, frame {frame} ({f['status']})",
        truth_joints=truth_joints,
    )
