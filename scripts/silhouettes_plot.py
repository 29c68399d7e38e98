"""Rule `silhouettes_plot`: one frame's silhouettes outlined on every view's image."""

from perfcap.logs import run_stage
from perfcap.stages import run_silhouettes_plot


def main() -> None:
    frame = int(snakemake.wildcards.frame)
    run_silhouettes_plot(snakemake.params.dataset, frame, snakemake.output[0])


run_stage(main, snakemake.log[0])
