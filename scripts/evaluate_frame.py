"""Rule `evaluate_frame`: one frame's metrics."""

from perfcap.logs import run_stage
from perfcap.stages import run_evaluate_frame


def main() -> None:
    run_evaluate_frame(
        snakemake.params.dataset,
        int(snakemake.wildcards.frame),
        snakemake.input.fit,
        snakemake.input.model,
        snakemake.output[0],
        targets=snakemake.input.get("targets"),
        timing=snakemake.input.get("timing"),
    )


run_stage(main, snakemake.log[0])
