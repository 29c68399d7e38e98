"""Rule `plots`: error curves, bone lengths and the animation."""

from perfcap.logs import run_stage
from perfcap.stages import run_sequence_plots


def main() -> None:
    run_sequence_plots(
        snakemake.params.dataset,
        snakemake.input.metrics,
        snakemake.input.fits,
        snakemake.input.model,
        dict(snakemake.output.items()),
        snakemake.params.animation_frames,
    )


run_stage(main, snakemake.log[0])
