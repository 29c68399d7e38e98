"""Rule `check`: the dataset's check summary, written once the cameras, the model and
every frame passed theirs."""

from perfcap.check import summarise_checks
from perfcap.io import atomic_output
from perfcap.logs import run_stage


def main() -> None:
    with atomic_output(snakemake.output[0]) as tmp:
        tmp.write_text(summarise_checks(snakemake.input.dataset, snakemake.input.frames))


run_stage(main, snakemake.log[0])
