"""Rules `check_dataset` and `check_frames_<dataset>_<first>_<last>`: validate a dataset's
cameras, model and ground truth, or the silhouettes of a block of frames, and write the
summary of each (fails on any problem, naming the first)."""

from perfcap.check import check_dataset, format_summary
from perfcap.errors import InputError
from perfcap.io import atomic_output
from perfcap.logs import run_stage
from perfcap.stages import open_spec


def main() -> None:
    spec = snakemake.params.dataset
    # Every view, the held-out ones too: they are evaluated.
    dataset = open_spec(spec, holdout=True)
    frames = snakemake.params.frames
    # The cameras, model and ground truth (no frame), or each frame of a block.
    reports = [check_dataset(dataset, frames=[f]) for f in frames] or [
        check_dataset(dataset, frames=[])
    ]
    errors = [e for report in reports for e in report.errors]
    if errors:
        raise InputError(f"{len(errors)} problem(s), first: {errors[0]}")
    for report, out in zip(reports, snakemake.output, strict=True):
        with atomic_output(out) as tmp:
            tmp.write_text(format_summary(dataset, report) + "\n")


run_stage(main, snakemake.log[0])
