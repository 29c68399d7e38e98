# SLURM cluster runs: `snakemake --workflow-profile workflow/profiles/slurm`.
# Needs `python3 -m pip install snakemake-executor-plugin-slurm` on the submit host.
# Jobs are submitted with --export=ALL: the submitting shell's PATH / venv / PYTHONPATH
# must also make perfcap importable on the compute nodes (e.g. a shared venv).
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
# First status check 10 s after a submission (the plugin's default, 40 s, is paid at every
# dependency level: a 5-frame run took 242 s with it, 112 s with 10). With squeue, the
# cluster's MinJobAge must be at least 3x this value.
slurm-init-seconds-before-status-checks: 10
# The track jobs (a block of `workflow.chain_frames` frames each) follow one another:
# `workflow.chain_group` puts them in one group, "chain", so that the whole chain is one
# submission instead of paying the queue's latency per block (hulls and evaluations stay
# separate, in parallel).
# A group asks SLURM for the sum of its jobs' runtimes: each block asks a minute a frame
# (at least 5), so keep the partition's MaxTime above the frames' count in minutes.
config:
  - "workflow={chain_group: chain}"
group-components:
  - chain=1000
