"""Track rules (`track_<dataset>_<first>_<last>`): a block of frames' partitions and fits,
each frame starting from the fit before it."""

from perfcap.logs import run_stage
from perfcap.stages import run_chain


def main() -> None:
    run_chain(
        snakemake.input.model,
        snakemake.params.frames,
        snakemake.params.partition,
        snakemake.params.track,
        snakemake.output.targets,
        snakemake.output.npz,
        snakemake.output.ply,
        snakemake.output.timing,
        hulls=snakemake.input.hulls,
        previous=snakemake.input.get("previous"),
        before_previous=snakemake.input.get("before_previous"),
        dataset=snakemake.params.dataset,
        register=snakemake.params.register,
        journal=snakemake.params.journal,
    )


run_stage(main, snakemake.log[0])
