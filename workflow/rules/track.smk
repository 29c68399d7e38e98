# Tracking: frame f starts from the fit of frame f-1 (the first frame is the model).
# For each frame, the hull's points are sorted into body parts (the partition, trained
# on fit f-1) and the model is fitted to them. Every frame waits for the previous fit,
# so a job per frame would pay a process start and the imports (about 0.5 s) on that
# chain at every frame: one job tracks a block of `workflow.chain_frames` frames, still
# writing each frame's files, and the blocks follow one another. One rule per block,
# named track_<dataset>_<first>_<last>: a rule's output files are fixed patterns, and a
# block's frames are known only from the dataset.

for ds in DATASETS:
    for block in chain_blocks(ds):

        rule:
            name:
                block_rule("track", ds, block)
            input:
                **chain_inputs(ds, block),
            output:
                **chain_outputs(ds, block),
            # The chain is the critical path: schedule it before free jobs.
            priority: 2
            # On a cluster (the SLURM profile sets workflow.chain_group), the whole chain
            # is one submission: its jobs follow one another anyway. None locally, where
            # Snakemake runs groups' jobs apart but checks a group's paths over the DAG.
            group:
                chain_group(ds)
            resources:
                runtime=chain_minutes(block),
            params:
                **chain_params(ds, block),
            log:
                f"results/{ds}/logs/track/{block_name(block)}.log",
            benchmark:
                f"results/{ds}/benchmarks/track/{block_name(block)}.tsv"
            conda:
                "../envs/perfcap.yaml"
            script:
                "../../scripts/track.py"
