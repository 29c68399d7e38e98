"""Rule `background`: every camera's empty scene, learnt from its plate."""

from perfcap.logs import run_stage
from perfcap.stages import run_background


def main() -> None:
    run_background(snakemake.params.dataset, snakemake.params.silhouettes, snakemake.output[0])


run_stage(main, snakemake.log[0])
