# Local runs (picked up automatically by `snakemake`): two cores; keep going past a
# failed frame chain so other datasets finish; after a crash or kill, redo the jobs
# that were running (their outputs are incomplete) instead of stopping with an error.
cores: 2
keep-going: true
rerun-incomplete: true
printshellcmds: false
rerun-triggers: [mtime, params, input, software-env, code]
