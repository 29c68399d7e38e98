"""One function per workflow stage: read inputs, call the library, write outputs.

The Snakemake scripts and the ``perfcap`` command both call these, so a stage run by
hand does exactly what the workflow does. Parameters arrive as the effective config
section of the dataset (see :func:`perfcap.config.stage_params`).
"""

from __future__ import annotations

import logging
import os
import time

import numpy as np

from perfcap.dataset import Dataset, open_dataset

logger = logging.getLogger("perfcap")

PathLike = str | os.PathLike


def open_spec(spec: dict) -> Dataset:
    """Open a dataset from ``{"path", "format", "frames"}`` (frames may be absent)."""
    frames = tuple(spec["frames"]) if spec.get("frames") else None
    return open_dataset(spec["path"], format=spec.get("format", "native"), frames=frames)


def run_model(spec: dict, params: dict, out: PathLike) -> None:
    """Stage ``model``: prepare the dataset's reference model for tracking."""
    from perfcap.model import model_from_dataset, save_model

    start = time.perf_counter()
    model = model_from_dataset(open_spec(spec), **params)
    save_model(out, model)
    logger.info(
        "model: %d vertices, %d patches, mean edge %.1f mm in %.2f s",
        model.n_vertices,
        model.n_patches,
        1000 * model.mean_edge,
        time.perf_counter() - start,
    )


def frame_masks(dataset: Dataset, frame: int) -> list[np.ndarray | None]:
    """Silhouettes of a frame in camera order; ``None`` where a view's file is absent."""
    dataset.check_frame(frame)
    return [
        dataset.silhouette(cam.name, frame)
        if dataset.silhouette_path(cam.name, frame).exists()
        else None
        for cam in dataset.cameras
    ]


def run_hull(spec: dict, frame: int, params: dict, out: PathLike) -> None:
    """Stage ``hull``: carve one frame's visual hull and write it as PLY."""
    from perfcap.hull import carve_hull, write_hull

    dataset = open_spec(spec)
    masks = frame_masks(dataset, frame)
    options = dict(params)
    if options.get("box") is not None:
        options["box"] = np.asarray(options["box"], dtype=np.float64)
    result = carve_hull(dataset.cameras, masks, frame=frame, **options)
    write_hull(out, result)
    missing = [c.name for c, m in zip(dataset.cameras, masks, strict=True) if m is None]
    logger.info(
        "hull frame %d: %d vertices%s%s",
        frame,
        len(result.vertices),
        " (empty)" if result.empty else "",
        f", missing views {', '.join(missing)}" if missing else "",
    )


def run_partition(
    hull: PathLike,
    model: PathLike,
    previous: PathLike,
    before_previous: PathLike | None,
    frame: int,
    params: dict,
    out: PathLike,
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
        ``fit/<frame-2>.npz``, for the per-vertex motion allowance (None: no motion).
    frame : int
    params : dict
        The ``partition`` section.
    out : path-like
        ``targets/<frame>.npz``.
    """
    from perfcap.fit import load_fit
    from perfcap.hull import read_hull
    from perfcap.model import load_model
    from perfcap.partition import observed_motion, partition_frame, save_targets

    tm = load_model(model)
    prev = load_fit(previous, tm.n_vertices)["vertices"]
    motion = None
    if before_previous is not None:
        motion = observed_motion(prev, load_fit(before_previous, tm.n_vertices)["vertices"])
    h = read_hull(hull)
    targets = partition_frame(
        h.vertices,
        h.normals,
        prev,
        tm.labels,
        mean_edge=tm.mean_edge,
        motion=motion,
        frame=frame,
        **params,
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


def _fit_targets(method: str, targets: PathLike | None, hull: PathLike | None):
    from perfcap.track import Targets, unrestricted_targets

    if method == "huang2013":
        from perfcap.partition import GROUP_JOINT, load_targets

        t = load_targets(targets)
        keep = t["keep"]
        return Targets(
            t["points"][keep].astype(np.float64),
            t["normals"][keep].astype(np.float64),
            t["part"][keep].astype(np.int64),
            t["group"][keep] == GROUP_JOINT,
        )
    from perfcap.hull import read_hull

    h = read_hull(hull)
    return unrestricted_targets(h.vertices, h.normals)


def run_track(
    model: PathLike,
    frame: int,
    params: dict,
    out_npz: PathLike,
    out_ply: PathLike,
    previous: PathLike | None = None,
    targets: PathLike | None = None,
    hull: PathLike | None = None,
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
        ``hull/<frame>.ply`` (the methods without partition).

    Returns
    -------
    str
        The fit's status.
    """
    from perfcap.fit import load_fit, save_fit
    from perfcap.model import load_model
    from perfcap.track import TrackOptions, TrackState, patch_model, track_frame

    tm = load_model(model)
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
            seconds=0.0,
            status="reference",
            method=opts.method,
            frame=frame,
        )
        logger.info("track frame %d: the reference model (first frame)", frame)
        return "reference"
    pm = patch_model(tm)
    prev = load_fit(previous, tm.n_vertices)
    if len(prev["patch_t"]) != Np:
        from perfcap.errors import InputError

        raise InputError(f"{previous}: has {len(prev['patch_t'])} patches, the model {Np}")
    init = TrackState(prev["patch_R"], prev["patch_t"], prev["joints"])
    result = track_frame(pm, _fit_targets(opts.method, targets, hull), init, opts)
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
        seconds=result.seconds,
        status=result.status,
        method=opts.method,
        frame=frame,
    )
    logger.info(
        "track frame %d: %s after %d iterations in %.2f s",
        frame,
        result.status,
        result.iterations,
        result.seconds,
    )
    return result.status
