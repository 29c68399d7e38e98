"""Rule `synth`: render a synthetic dataset with ground truth."""

from perfcap.logs import run_stage
from perfcap.synth import write_synthetic_dataset


def main() -> None:
    write_synthetic_dataset(
        snakemake.output[0], snakemake.params.synth, name=snakemake.wildcards.ds
    )


run_stage(main, snakemake.log[0])
