"""Rules `check` and `check_frame`: validate a dataset's cameras, model and ground truth,
or one frame's silhouettes, and write the summary (fails on any problem)."""

from perfcap.check import check_dataset, format_summary
from perfcap.errors import InputError
from perfcap.io import atomic_output
from perfcap.logs import run_stage
from perfcap.stages import open_spec


def main() -> None:
    spec = snakemake.params.dataset
    # Every view, the held-out ones too: they are evaluated.
    dataset = open_spec(spec, holdout=True)
    report = check_dataset(dataset, frames=snakemake.params.frames)
    summary = format_summary(dataset, report)
    if not report.ok:
        raise InputError(f"{len(report.errors)} problem(s), first: {report.errors[0]}")
    with atomic_output(snakemake.output[0]) as tmp:
        tmp.write_text(summary + "\n")


run_stage(main, snakemake.log[0])
