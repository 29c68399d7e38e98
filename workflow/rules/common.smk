# Helpers shared by every rule file: config validation, dataset paths, frame lists,
# parameters per dataset and the previous-frame input function.

import re
from functools import cache
from pathlib import Path

from snakemake.exceptions import WorkflowError

from perfcap.config import stage_params, validate_config
from perfcap.dataset import frame_name, list_frames
from perfcap.errors import InputError

CONFIG_SCHEMA = str(Path(workflow.basedir) / "workflow" / "schemas" / "config.schema.yaml")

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
        return list_frames(entry["path"], dataset_format(ds))
    except InputError as exc:
        raise WorkflowError(f"dataset {ds}: {exc}") from None


def frame_names(ds):
    """Frame numbers of a dataset as 6-digit strings."""
    return [frame_name(f) for f in dataset_frames(ds)]


def dataset_frame_range(ds):
    """The dataset's [first, last] frames, as passed to readers."""
    frames = dataset_frames(ds)
    return [frames[0], frames[-1]]


def dataset_input(wildcards):
    """What a stage reading the dataset depends on: the synthetic dataset, if any."""
    if is_synthetic(wildcards.ds):
        return dataset_dir(wildcards.ds)
    return []


def dataset_spec(wildcards):
    """Where and how a script opens the dataset."""
    ds = wildcards.ds
    return {"path": dataset_dir(ds), "format": dataset_format(ds), "frames": dataset_frame_range(ds)}


def allows_missing_views(wildcards):
    """Whether absent silhouettes are expected (a synthetic dataset with dropped views)."""
    if is_synthetic(wildcards.ds):
        return bool(synth_params(wildcards)["noise"]["dropped_views"])
    return False


def synth_params(wildcards):
    """Effective synth parameters of a dataset."""
    return stage_params(config, wildcards.ds, "synth", CONFIG_SCHEMA)


def previous_frame(wildcards):
    """The frame before ``wildcards.frame`` in the dataset, or None for the first frame."""
    frames = dataset_frames(wildcards.ds)
    index = frames.index(int(wildcards.frame))
    return None if index == 0 else frames[index - 1]


def previous_fit(wildcards):
    """The fit that frame f starts from: fit f-1, or the reference model at the first frame."""
    prev = previous_frame(wildcards)
    if prev is None:
        return f"results/{wildcards.ds}/model.npz"
    return f"results/{wildcards.ds}/fit/{frame_name(prev)}.npz"


def all_targets():
    """Everything `snakemake` builds by default."""
    return [f"results/{ds}/check.txt" for ds in DATASETS]
