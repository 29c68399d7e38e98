# SLURM cluster runs: `snakemake --workflow-profile workflow/profiles/slurm`.
# Needs `pip install snakemake-executor-plugin-slurm`. Adjust partition and limits.
executor: slurm
jobs: 100
latency-wait: 30
keep-going: true
rerun-triggers: [mtime, params, input, software-env, code]
default-resources:
  slurm_partition: main
  runtime: 30
  mem_mb: 4000
  cpus_per_task: 1
# Without SLURM accounting, ask squeue for job states.
slurm-status-command: squeue
