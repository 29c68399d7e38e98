"""Rule `evaluate`: the per-frame metrics table and the sequence summary."""

from perfcap.logs import run_stage
from perfcap.stages import run_summary


def main() -> None:
    run_summary(
        snakemake.input.frames,
        snakemake.input.benchmarks,
        snakemake.output.metrics,
        snakemake.output.summary,
    )


run_stage(main, snakemake.log[0])
