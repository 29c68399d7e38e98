"""Rule `frame_plots`: one frame's silhouette overlays and mesh picture."""

from perfcap.logs import run_stage
from perfcap.stages import run_frame_plots


def main() -> None:
    run_frame_plots(
        snakemake.params.dataset,
        int(snakemake.wildcards.frame),
        snakemake.input.fit,
        snakemake.input.model,
        snakemake.output.overlay,
        snakemake.output.mesh,
    )


run_stage(main, snakemake.log[0])
