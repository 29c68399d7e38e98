# SLURM cluster runs: `snakemake --workflow-profile workflow/profiles/slurm`.
# Needs `python3 -m pip install snakemake-executor-plugin-slurm` on the submit host.
# Set the partition (and account, if your site needs one) below.
executor: slurm
jobs: 100
latency-wait: 60
keep-going: true
rerun-incomplete: true
default-resources:
  slurm_partition: main
  runtime: 30
  mem_mb: 4000
  cpus_per_task: 1
# Without SLURM accounting (sacct), ask squeue for job states.
slurm-status-command: squeue
# Each frame's partition and fit depend on the previous fit, so submitting them one by
# one pays the queue latency twice per frame. Grouping the chain submits one job per
# dataset for partition + track (hulls and evaluations stay separate, in parallel).
groups:
  - partition=chain
  - track=chain
group-components:
  - chain=1000
