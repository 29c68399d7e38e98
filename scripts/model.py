"""Rule `model`: prepare the reference model for tracking."""

from pathlib import Path

from perfcap.logs import run_stage
from perfcap.stages import run_model


def main() -> None:
    registered = snakemake.input.get("registered")
    run_model(
        snakemake.params.dataset,
        snakemake.params.model,
        snakemake.output[0],
        model_dir=Path(registered).parent if registered else None,
    )


run_stage(main, snakemake.log[0])
