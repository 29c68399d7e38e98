"""Hull rules (`hull_<dataset>_<first>_<last>`): the visual hull of each frame of a block."""

from perfcap.logs import run_stage
from perfcap.stages import run_hulls


def main() -> None:
    run_hulls(
        snakemake.params.dataset, snakemake.params.frames, snakemake.params.hull, snakemake.output
    )


run_stage(main, snakemake.log[0])
