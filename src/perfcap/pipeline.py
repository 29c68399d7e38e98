"""The stages chained in memory, for tests, benchmarks and experiments.

The workflow runs the same functions stage by stage through files; this module runs
them in one process so a whole sequence can be measured without Snakemake.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from perfcap.dataset import Dataset
from perfcap.errors import InputError


@dataclass
class FrameOutput:
    """Everything computed for one frame."""

    frame: int
    hull_points: int
    targets: dict[str, np.ndarray]
    fit: object
    seconds: dict[str, float] = field(default_factory=dict)


def track_sequence(
    dataset: Dataset,
    frames: list[int] | None = None,
    model_options: dict | None = None,
    hull_options: dict | None = None,
    partition_options: dict | None = None,
    track_options: dict | None = None,
    model_dir=None,
) -> Iterator[FrameOutput]:
    """Run hull, partition and tracking over frames, each frame from the previous fit.

    The first frame of ``frames`` is the reference pose (its fit is the model).

    Parameters
    ----------
    dataset : Dataset
        With a reference model.
    frames : list of int, optional
        Consecutive frames to process (default: all).
    model_options, hull_options, partition_options, track_options : dict, optional
        Keyword options of :func:`perfcap.model.model_from_dataset`,
        :func:`perfcap.hull.carve_hull`, :func:`perfcap.partition.partition_frame` and
        :class:`perfcap.track.TrackOptions`.
    model_dir : path-like, optional
        A registered model folder, used instead of the dataset's own model.

    Yields
    ------
    FrameOutput
        One per frame after the first.
    """
    from perfcap import track as tr
    from perfcap.hull import carve_hull
    from perfcap.model import model_from_dataset
    from perfcap.partition import (
        frame_options,
        observed_motion,
        partition_frame,
        rejected_share,
        support_margin,
        unexplained_support,
    )
    from perfcap.recovery import recover_if_lost, recover_limbs
    from perfcap.silhouette import distance_fields
    from perfcap.stages import frame_masks, needs_fields, track_articulated

    frames = list(dataset.frames if frames is None else frames)
    if not frames:
        raise InputError("track_sequence: no frames")
    model = model_from_dataset(dataset, model_dir=model_dir, **(model_options or {}))
    pm = tr.patch_model(model)
    opts = tr.TrackOptions(**(track_options or {}))
    state = tr.rest_state(pm, model.joints)
    previous: list[np.ndarray] = [model.vertices]  # the last two fits' vertices
    articulated: dict = {}  # the skeleton-only baseline's own state, carried frame to frame
    for frame in frames[1:]:
        t0 = time.perf_counter()
        masks = frame_masks(dataset, frame)
        hull = carve_hull(dataset.cameras, masks, frame=frame, **(hull_options or {}))
        t1 = time.perf_counter()
        if opts.method == "huang2013":
            motion = observed_motion(previous[-1], previous[-2] if len(previous) > 1 else None)
            margin = support_margin(partition_options or {}, model.mean_edge)
            supported = None
            if margin is not None:
                supported = unexplained_support(
                    hull.vertices,
                    dataset.cameras,
                    masks,
                    previous[-1],
                    model.faces,
                    margin,
                    pm.winding,
                )
            targets = partition_frame(
                hull.vertices,
                hull.normals,
                previous[-1],
                model.labels,
                mean_edge=model.mean_edge,
                motion=motion,
                frame=frame,
                supported=supported,
                **frame_options(partition_options or {}, motion),
            )
            tg = tr.partitioned_targets(targets)
            rejected = rejected_share(targets)
        else:
            targets = {"points": hull.vertices, "normals": hull.normals}
            tg = tr.unrestricted_targets(hull.vertices, hull.normals)
            rejected = 0.0
        t2 = time.perf_counter()
        if opts.method == "articulated_icp":
            fit = track_articulated(model, articulated, tg, opts)
            articulated = fit.extra
        else:
            use = opts.method == "huang2013" and opts.lambda_s > 0  # the baselines never do
            fields = distance_fields(dataset.cameras, masks) if needs_fields(opts) else None
            fit = tr.track_frame(pm, tg, state, opts, fields if use else None)
            if opts.recover:
                fit = recover_if_lost(
                    model,
                    fit,
                    hull,
                    dataset.cameras,
                    masks,
                    dataset.up,
                    fields,
                    frame,
                    state.joints,
                    rejected=rejected,
                )
            if opts.recover_limbs:
                fit = recover_limbs(
                    model,
                    pm,
                    fit,
                    tg,
                    hull,
                    dataset.cameras,
                    masks,
                    dataset.up,
                    opts,
                    frame,
                    fields if use else None,
                )
            refine = tr.refinement_fields(dataset.cameras, masks, hull, fields, opts)
            fit = tr.refine_output(fit, pm, refine, opts)
        t3 = time.perf_counter()
        state = fit.state
        previous = [previous[-1], fit.surface]
        yield FrameOutput(
            frame,
            len(hull.vertices),
            targets,
            fit,
            {"hull": t1 - t0, "partition": t2 - t1, "track": t3 - t2},
        )
