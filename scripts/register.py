"""Rule `register`: fit the built-in body to one frame and write the model folder."""

from pathlib import Path

from perfcap.logs import run_stage
from perfcap.stages import run_register


def main() -> None:
    frame, first, later = snakemake.params.frames
    run_register(
        snakemake.params.dataset,
        frame,
        snakemake.input.hull,
        snakemake.params.register,
        Path(snakemake.output.mesh).parent,
        figure=snakemake.output.figure,
        first_frame=first if frame != first else None,
        first_hull=snakemake.input.get("first_hull"),
        later_hulls=dict(zip(later, snakemake.input.later, strict=True)),
    )


run_stage(main, snakemake.log[0])
