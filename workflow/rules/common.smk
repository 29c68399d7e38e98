# Helpers shared by every rule file: config validation, dataset paths, frame lists,
# parameters per dataset and the previous-frame input function.

import re
from functools import cache
from pathlib import Path

from snakemake.exceptions import WorkflowError

from perfcap.config import SCHEMA_PATH, stage_params, validate_config
from perfcap.dataset import calibration_files, frame_name, list_frames, silhouette_files
from perfcap.errors import InputError
from perfcap.register import later_frames
from perfcap.stages import report_frames
from perfcap.video import VideoLayout, recording_files

CONFIG_SCHEMA = str(SCHEMA_PATH)

try:
    validate_config(config, CONFIG_SCHEMA)
except InputError as exc:
    raise WorkflowError(str(exc)) from None

DATASETS = sorted(config["datasets"])


wildcard_constraints:
    ds="|".join(re.escape(d) for d in DATASETS),
    frame=r"\d{6}",


def is_synthetic(ds):
    """Whether a dataset is made by the synth rule."""
    return "synth" in config["datasets"][ds]


def dataset_dir(ds):
    """Folder of a dataset's inputs (native layout for synthetic data)."""
    if is_synthetic(ds):
        return f"results/{ds}/dataset"
    return config["datasets"][ds]["path"]


def dataset_format(ds):
    """Layout of a dataset folder."""
    if is_synthetic(ds):
        return "native"
    return config["datasets"][ds].get("format", "native")


def is_video(ds):
    """Whether a dataset is a video recording (silhouettes made by the workflow)."""
    return dataset_format(ds) == "video"


#: Keys of a video dataset's entry that say where its files are.
VIDEO_KEYS = ("take", "plate", "calibration", "units", "frame_offsets")


def video_spec(ds):
    """A video dataset's layout and the folder its silhouettes go to (None otherwise)."""
    if not is_video(ds):
        return None
    entry = config["datasets"][ds]
    spec = {key: entry[key] for key in VIDEO_KEYS if key in entry}
    spec["silhouettes"] = f"results/{ds}/silhouettes"
    return spec


def silhouettes_record(ds, frame):
    """The silhouettes stage's record of one frame of a video dataset."""
    return f"results/{ds}/silhouettes/{frame_name(int(frame))}.json"


@cache
def dataset_frames(ds):
    """Frame numbers of a dataset, in order."""
    entry = config["datasets"][ds]
    if is_synthetic(ds):
        return list(range(stage_params(config, ds, "synth", CONFIG_SCHEMA)["frames"]))
    if "frames" in entry:
        first, last = entry["frames"]
        return list(range(first, last + 1))
    try:
        return list_frames(entry["path"], dataset_format(ds), video_spec(ds))
    except InputError as exc:
        raise WorkflowError(f"dataset {ds}: {exc}") from None


def frame_names(ds):
    """Frame numbers of a dataset as 6-digit strings."""
    return [frame_name(f) for f in dataset_frames(ds)]


def dataset_frame_range(ds):
    """The dataset's [first, last] frames, as passed to readers."""
    frames = dataset_frames(ds)
    return [frames[0], frames[-1]]


def recorded_files(ds, frames=()):
    """What a stage reading dataset ``ds`` depends on: the synthetic dataset's folder, or
    a recorded dataset's calibration and the silhouettes of ``frames``.

    Only files that exist: a missing one is for the check to name, in one line.
    """
    if is_synthetic(ds):
        return [dataset_dir(ds)]
    path, layout = dataset_dir(ds), dataset_format(ds)
    try:
        files = list(calibration_files(path, layout, video_spec(ds)))
        if is_video(ds):
            # A video's silhouettes are the silhouettes stage's: its record, made last.
            return [str(f) for f in files if f.is_file()] + [
                silhouettes_record(ds, frame) for frame in frames
            ]
        for frame in frames:
            files += silhouette_files(path, layout, int(frame))
    except InputError as exc:
        raise WorkflowError(f"dataset {ds}: {exc}") from None
    return [str(f) for f in files if f.is_file()]


@cache
def recording(ds):
    """A video dataset's takes, plates and calibration files (found once per run)."""
    try:
        files = recording_files(dataset_dir(ds), VideoLayout.from_spec(video_spec(ds)))
    except InputError as exc:
        raise WorkflowError(f"dataset {ds}: {exc}") from None
    return [str(f) for f in files]


def recording_input(wildcards):
    """A video dataset's takes, plates and calibration (what its silhouettes come from)."""
    return recording(wildcards.ds)


def dataset_input(wildcards):
    """The dataset files of a whole-sequence stage (export, plots): calibration."""
    return recorded_files(wildcards.ds)


def model_files(ds):
    """A recorded dataset's own reference model files (none for synthetic data)."""
    folder = Path(dataset_dir(ds)) / "model"
    if is_synthetic(ds) or not folder.is_dir():
        return []
    return [str(p) for p in sorted(folder.iterdir()) if p.is_file()]


def check_input(wildcards):
    """What the dataset check reads: the calibration and the reference model, if any,
    with the first frame's silhouettes (a supplied model must be registered to them)."""
    ds = wildcards.ds
    own = model_files(ds)
    first = dataset_frames(ds)[:1] if own else []
    if is_video(ds):
        # The recording itself; silhouettes are made after this check.
        return {"dataset": recording_input(wildcards), "model": own}
    return {"dataset": recorded_files(ds, first), "model": own}


def frame_input(wildcards):
    """The dataset files of one frame's stage: calibration and that frame's silhouettes
    (a corrected silhouette reruns that frame's hull and what follows, nothing else)."""
    return recorded_files(wildcards.ds, [wildcards.frame])


def check_file(ds, frame):
    """A frame's check."""
    return f"results/{ds}/check/{frame_name(int(frame))}.txt"


def block_rule(stage, ds, block):
    """The rule of a block of frames, ``<stage>_<dataset>_<first>_<last>`` (letters,
    digits and underscores: a rule name)."""
    name = re.sub(r"\W", "_", ds)
    return f"{stage}_{name}_{block[0]}_{block[-1]}"


def block_checks(ds, block):
    """Each frame's check of a block."""
    return [check_file(ds, f) for f in block]


def frame_check_files(wildcards):
    """Every frame's check."""
    return [check_file(wildcards.ds, f) for f in dataset_frames(wildcards.ds)]


def checks(wildcards, frames=()):
    """The checks a stage waits for: those of the cameras and model and of ``frames``
    (the files the stage reads), and the whole dataset's as an ancient input.

    Ancient, so that the dataset check, rerun because one file changed, reruns only the
    stages reading that file. The stages' own checks are plain inputs because Snakemake
    skips the other rerun reasons of a job below a rerun one that it reaches by ancient
    inputs alone (snakemake 9 dag.update_needrun masks it).
    """
    return dataset_checks(wildcards.ds, frames)


def dataset_checks(ds, frames=()):
    """:func:`checks` of dataset ``ds``."""
    own = [f"results/{ds}/check/dataset.txt"] + [check_file(ds, f) for f in frames]
    return {"own_checks": own, "dataset_check": ancient(f"results/{ds}/check.txt")}


def frame_checks(wildcards):
    """The checks a frame's stage waits for (see :func:`checks`)."""
    return checks(wildcards, [int(wildcards.frame)])


def dataset_spec(wildcards):
    """Where and how a script opens the dataset, and the views held out of the fit (a
    change of them reruns every stage that reads the dataset)."""
    return spec_of(wildcards.ds)


def spec_of(ds):
    """:func:`dataset_spec` of dataset ``ds``."""
    entry = config["datasets"][ds]
    return {
        "path": dataset_dir(ds),
        "format": dataset_format(ds),
        "frames": dataset_frame_range(ds),
        "holdout": stage_params(config, ds, "evaluate", CONFIG_SCHEMA)["holdout_views"],
        "up": entry.get("up"),
        "fps": entry.get("fps"),
        "missing_views": entry.get("missing_views"),
        "video": video_spec(ds),
    }


def synth_params(wildcards):
    """Effective synth parameters of a dataset."""
    return stage_params(config, wildcards.ds, "synth", CONFIG_SCHEMA)


def has_own_model(ds):
    """Whether a dataset supplies its reference model (else `register` fits one)."""
    if is_synthetic(ds):
        return bool(stage_params(config, ds, "synth", CONFIG_SCHEMA)["model"])
    return (Path(dataset_dir(ds)) / "model" / "mesh.ply").is_file()


def register_params(wildcards):
    """Effective registration parameters of a dataset."""
    return stage_params(config, wildcards.ds, "register", CONFIG_SCHEMA)


def registered_frame(ds):
    """The frame the registration fits (`register.frame`, else the first frame)."""
    frame = stage_params(config, ds, "register", CONFIG_SCHEMA)["frame"]
    frames = dataset_frames(ds)
    if frame is None:
        return frames[0]
    if frame not in frames:
        raise WorkflowError(
            f"dataset {ds}: register.frame {frame} is not among its frames "
            f"{frames[0]}-{frames[-1]}"
        )
    return frame


def shape_frames(ds):
    """The frames after the registered one whose poses refine the shape
    (`register.shape_frames`, `register.shape_stride`)."""
    p = stage_params(config, ds, "register", CONFIG_SCHEMA)
    return later_frames(
        dataset_frames(ds), registered_frame(ds), p["shape_frames"], p["shape_stride"]
    )


def register_inputs(wildcards):
    """The registered frame's hull, the later ones that refine the shape, and the first
    frame's (which the model is posed to)."""
    ds = wildcards.ds
    frame, first = registered_frame(ds), dataset_frames(ds)[0]
    later = shape_frames(ds)
    inputs = {"hull": hull_files(ds, [frame])[0], "later": hull_files(ds, later)}
    if frame != first:
        inputs["first_hull"] = hull_files(ds, [first])[0]
    read = sorted({frame, first, *later})
    inputs["dataset"] = recorded_files(ds, read)
    inputs.update(checks(wildcards, read))
    return inputs


def register_frames(wildcards):
    """``[registered frame, first frame, [later frames]]``, for the register script."""
    ds = wildcards.ds
    return [registered_frame(ds), dataset_frames(ds)[0], shape_frames(ds)]


def model_inputs(wildcards):
    """The reference model: the dataset's own, else the registered one."""
    ds = wildcards.ds
    inputs = {"dataset": recorded_files(ds), **checks(wildcards)}
    if has_own_model(ds):
        inputs["own"] = model_files(ds)
        return inputs
    inputs["registered"] = f"results/{ds}/model/mesh.ply"
    return inputs


def model_params(wildcards):
    """Effective model-preparation parameters of a dataset."""
    return stage_params(config, wildcards.ds, "model", CONFIG_SCHEMA)


def hull_blocks(ds):
    """Each track block cut into blocks of ``workflow.hull_frames`` frames, one hull job
    each: inside a track block, so that a corrected silhouette, which reruns its track
    block's checks, reruns the hulls of that block only."""
    size = stage_params(config, ds, "workflow", CONFIG_SCHEMA)["hull_frames"]
    return [b[i : i + size] for b in chain_blocks(ds) for i in range(0, len(b), size)]


def hull_files(ds, frames):
    """The hull PLY of each frame."""
    return [f"results/{ds}/hull/{frame_name(f)}.ply" for f in frames]


def hull_inputs(ds, block):
    """What a hull job reads: the calibration and its frames' silhouettes, after their
    checks."""
    return {"dataset": recorded_files(ds, block), **dataset_checks(ds, block)}


def hull_priority(ds, block):
    """Hulls in frame order (priority between 1 and 2, the track jobs' being 2): the
    chain's first block starts as soon as its own hulls exist, not after most of them."""
    return 1 + 1 / (2 + hull_blocks(ds).index(block))


def hull_params(ds):
    """Effective hull parameters of a dataset."""
    return stage_params(config, ds, "hull", CONFIG_SCHEMA)


def track_params(wildcards):
    """Effective tracking parameters of a dataset."""
    return stage_params(config, wildcards.ds, "track", CONFIG_SCHEMA)


def frame_before(ds, frame, steps=1):
    """The frame ``steps`` before ``frame`` in the dataset, or None before the first."""
    frames = dataset_frames(ds)
    index = frames.index(int(frame)) - steps
    return frames[index] if index >= 0 else None


def fit_path(ds, frame):
    """The fit NPZ of a frame."""
    return f"results/{ds}/fit/{frame_name(frame)}.npz"


@cache
def chain_blocks(ds):
    """The dataset's frames cut into blocks of ``workflow.chain_frames`` consecutive
    frames, one track job each."""
    frames = dataset_frames(ds)
    size = stage_params(config, ds, "workflow", CONFIG_SCHEMA)["chain_frames"]
    return [tuple(frames[i : i + size]) for i in range(0, len(frames), size)]


def block_name(block):
    """``<first>-<last>`` of a block, as 6-digit frame names."""
    return f"{frame_name(block[0])}-{frame_name(block[-1])}"


def block_of(ds, frame):
    """The block holding ``frame``."""
    index = dataset_frames(ds).index(int(frame))
    return chain_blocks(ds)[index // len(chain_blocks(ds)[0])]


def chain_inputs(ds, block):
    """The model; the fits of the two frames before the block (the first frame's
    partition trains on f-1 and takes its motion allowance and the tracker's velocity
    from f-2); each tracked frame's hull, silhouettes (the silhouette term) and checks.
    The dataset's first frame is the reference: its fit is the model."""
    inputs = {"model": f"results/{ds}/model.npz"}
    previous, before = frame_before(ds, block[0]), frame_before(ds, block[0], 2)
    if previous is not None:
        inputs["previous"] = fit_path(ds, previous)
    if before is not None:
        inputs["before_previous"] = fit_path(ds, before)
    tracked = [f for f in block if frame_before(ds, f) is not None]
    inputs["hulls"] = hull_files(ds, tracked)
    if tracked:
        inputs["dataset"] = recorded_files(ds, tracked)
        inputs.update(dataset_checks(ds, tracked))
    return inputs


def chain_outputs(ds, block):
    """Each frame's partition, fit and mesh, and the block's per-frame timing table."""
    names = [frame_name(f) for f in block]
    return {
        "targets": [f"results/{ds}/targets/{f}.npz" for f in names],
        "npz": [f"results/{ds}/fit/{f}.npz" for f in names],
        "ply": [f"results/{ds}/fit/{f}.ply" for f in names],
        "timing": chain_timing(ds, block),
    }


def chain_params(ds, block):
    """The block's frames, the dataset and the partition, tracking and registration
    parameters; the folder keeping finished frames until the block ends."""
    return {
        "frames": list(block),
        "dataset": spec_of(ds),
        "partition": stage_params(config, ds, "partition", CONFIG_SCHEMA),
        "track": stage_params(config, ds, "track", CONFIG_SCHEMA),
        "register": stage_params(config, ds, "register", CONFIG_SCHEMA),
        "journal": f"results/{ds}/.resume/track_{block_name(block)}",
    }


def chain_timing(ds, block):
    """The block's table of seconds per frame."""
    return f"results/{ds}/timing/track_{block_name(block)}.tsv"


def chain_group(ds):
    """The group of a dataset's track jobs (``workflow.chain_group``; None: no group)."""
    return stage_params(config, ds, "workflow", CONFIG_SCHEMA)["chain_group"]


def chain_minutes(block):
    """A block's time limit on a cluster: a minute a frame (a frame takes seconds)."""
    return max(5, len(block))


def fits(ds):
    """Every fit of a dataset."""
    return [fit_path(ds, f) for f in dataset_frames(ds)]


def evaluate_frame_inputs(wildcards):
    """A frame's fit and the model (and the synthetic dataset, if any)."""
    ds = wildcards.ds
    inputs = {"fit": fit_path(ds, wildcards.frame), "model": f"results/{ds}/model.npz"}
    # The frame's seconds in its track job (fits store none, so they are reproducible).
    inputs["timing"] = chain_timing(ds, block_of(ds, wildcards.frame))
    inputs["dataset"] = frame_input(wildcards)
    inputs.update(frame_checks(wildcards))
    first = frame_before(ds, wildcards.frame) is None
    if not first and track_params(wildcards)["method"] == "huang2013":
        inputs["targets"] = f"results/{ds}/targets/{wildcards.frame}.npz"
    return inputs


def evaluated_frames(wildcards):
    """Every frame's metrics file."""
    return [f"results/{wildcards.ds}/eval/frames/{f}.json" for f in frame_names(wildcards.ds)]


def stage_benchmarks(wildcards):
    """Benchmark files of every job whose time the summary reports."""
    ds = wildcards.ds
    files = [f"results/{ds}/benchmarks/model.tsv"]
    if not has_own_model(ds):
        files.append(f"results/{ds}/benchmarks/register.tsv")
    files += [f"results/{ds}/benchmarks/track/{block_name(b)}.tsv" for b in chain_blocks(ds)]
    # Every hull job but one holding only the first frame (a hull the tracking never reads).
    blocks = [b for b in hull_blocks(ds) if b != (dataset_frames(ds)[0],)]
    files += [f"results/{ds}/benchmarks/hull/{block_name(b)}.tsv" for b in blocks]
    if is_synthetic(ds):
        files.append(f"results/{ds}/benchmarks/synth.tsv")
    return files


def export_inputs(wildcards):
    """Every fit, the model and the dataset (frame rate and up axis)."""
    inputs = {"fits": fits(wildcards.ds), "model": f"results/{wildcards.ds}/model.npz"}
    inputs["dataset"] = dataset_input(wildcards)
    inputs.update(checks(wildcards))
    return inputs


def plot_inputs(wildcards):
    """The metrics table, every fit, the model and the dataset."""
    ds = wildcards.ds
    inputs = {
        "metrics": f"results/{ds}/eval/metrics.csv",
        "fits": fits(ds),
        "model": f"results/{ds}/model.npz",
        "dataset": dataset_input(wildcards),
        **checks(wildcards),
    }
    return inputs


def pictured_frames(ds):
    """Frames with overlay and mesh pictures: three evenly spaced tracked frames."""
    return [frame_name(f) for f in report_frames(dataset_frames(ds))]


def silhouettes_params(wildcards):
    """Effective silhouettes parameters of a dataset."""
    return stage_params(config, wildcards.ds, "silhouettes", CONFIG_SCHEMA)


def silhouettes_inputs(wildcards):
    """A video frame's takes and the background models, after the dataset's check."""
    ds = wildcards.ds
    return {
        "background": f"results/{ds}/background.npz",
        "recording": recording_input(wildcards),
        "own_checks": [f"results/{ds}/check/dataset.txt"],
    }


def until(ds):
    """How far the default target goes for a dataset (config ``until``)."""
    return config["datasets"][ds].get("until", "track")


def all_targets():
    """Everything `snakemake` builds by default."""
    targets = []
    for ds in DATASETS:
        if is_video(ds):
            for frame in pictured_frames(ds):
                targets.append(f"results/{ds}/plots/silhouettes_{frame}.png")
        if until(ds) == "silhouettes":
            targets += [silhouettes_record(ds, f) for f in dataset_frames(ds)]
            continue
        if until(ds) == "hull":
            targets.append(f"results/{ds}/check.txt")
            targets += hull_files(ds, dataset_frames(ds))
            continue
        targets.append(f"results/{ds}/check.txt")
        targets.append(f"results/{ds}/eval/summary.json")
        targets.append(f"results/{ds}/export")
        targets.append(f"results/{ds}/plots/error_curves.png")
        if not has_own_model(ds):
            targets.append(f"results/{ds}/plots/register.png")
        for frame in pictured_frames(ds):
            targets.append(f"results/{ds}/plots/overlay_{frame}.png")
            targets.append(f"results/{ds}/plots/mesh_{frame}.png")
    return targets
