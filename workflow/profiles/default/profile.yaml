# Local runs (picked up automatically by `snakemake`): two cores, keep going past a
# failed frame chain of one dataset so other datasets finish, rerun jobs whose
# parameters or code changed.
cores: 2
keep-going: true
printshellcmds: false
rerun-triggers: [mtime, params, input, software-env, code]
