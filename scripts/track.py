"""Rule `track`: one frame's partition and fit, starting from the previous frame's fit."""

from perfcap.logs import run_stage
from perfcap.stages import run_frame


def main() -> None:
    run_frame(
        snakemake.input.model,
        int(snakemake.wildcards.frame),
        snakemake.params.partition,
        snakemake.params.track,
        snakemake.output.targets,
        snakemake.output.npz,
        snakemake.output.ply,
        previous=snakemake.input.get("previous"),
        hull=snakemake.input.get("hull"),
        before_previous=snakemake.input.get("before_previous"),
        dataset=snakemake.params.dataset,
        register=snakemake.params.register,
    )


run_stage(main, snakemake.log[0])
