"""Rule `hull`: the visual hull of one frame."""

from perfcap.logs import run_stage
from perfcap.stages import run_hull


def main() -> None:
    frame = int(snakemake.wildcards.frame)
    run_hull(snakemake.params.dataset, frame, snakemake.params.hull, snakemake.output[0])


run_stage(main, snakemake.log[0])
