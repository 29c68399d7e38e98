"""Rule `track`: fit one frame, starting from the previous frame's fit."""

from perfcap.logs import run_stage
from perfcap.stages import run_track


def main() -> None:
    run_track(
        snakemake.input.model,
        int(snakemake.wildcards.frame),
        snakemake.params.track,
        snakemake.output.npz,
        snakemake.output.ply,
        previous=snakemake.input.get("previous"),
        targets=snakemake.input.get("targets"),
        hull=snakemake.input.get("hull"),
        before_previous=snakemake.input.get("before_previous"),
        dataset=snakemake.params.dataset,
        register=snakemake.params.register,
    )


run_stage(main, snakemake.log[0])
