"""Rule `partition`: body parts and groups of one frame's hull points."""

from perfcap.logs import run_stage
from perfcap.stages import run_partition


def main() -> None:
    run_partition(
        snakemake.input.hull,
        snakemake.input.model,
        snakemake.input.previous,
        snakemake.input.get("before_previous"),
        int(snakemake.wildcards.frame),
        snakemake.params.partition,
        snakemake.output[0],
    )


run_stage(main, snakemake.log[0])
