"""Rule `model`: prepare the reference model for tracking."""

from perfcap.logs import run_stage
from perfcap.stages import run_model


def main() -> None:
    run_model(snakemake.params.dataset, snakemake.params.model, snakemake.output[0])


run_stage(main, snakemake.log[0])
