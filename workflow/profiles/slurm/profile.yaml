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
# A grouped chain asks SLURM for the sum of its jobs' runtimes (5 jobs x 30 min = 2.5 h
# for 5 frames, days for 175 frames, which pends forever above a partition's MaxTime).
# A frame's track job (partition + fit) takes seconds: keep the per-frame limit small.
set-resources:
  track:
    runtime: 5
# Each frame's track job depends on the previous fit, so submitting them one by one pays
# the queue latency per frame. Grouping the chain submits one job per dataset for every
# frame's track job (hulls and evaluations stay separate, in parallel).
groups:
  - track=chain
group-components:
  - chain=1000
