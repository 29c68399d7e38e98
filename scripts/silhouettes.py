"""Rule `silhouettes`: one frame's silhouettes of a video dataset, in every view."""

from perfcap.logs import run_stage
from perfcap.stages import run_silhouettes


def main() -> None:
    run_silhouettes(
        snakemake.params.dataset,
        int(snakemake.wildcards.frame),
        snakemake.params.silhouettes,
        snakemake.input.background,
        snakemake.output[0],
    )


run_stage(main, snakemake.log[0])
