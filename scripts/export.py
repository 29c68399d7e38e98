"""Rule `export`: skeleton.bvh, joints.csv and mesh.glb of the tracked sequence."""

from perfcap.logs import run_stage
from perfcap.stages import run_export


def main() -> None:
    run_export(
        snakemake.params.dataset, snakemake.input.fits, snakemake.input.model, snakemake.output[0]
    )


run_stage(main, snakemake.log[0])
