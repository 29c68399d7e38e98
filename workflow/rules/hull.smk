# Visual hulls (independent frames: these run in parallel, beside the track chain). One
# job carves a block of `workflow.hull_frames` frames, writing each frame's hull: a job
# per frame would pay a process start and the imports (about 0.5 s) for 0.1-0.3 s of
# carving, and the chain's first block waits for its hulls. One rule per block, named
# hull_<dataset>_<first>_<last>, as the track rules.

for ds in DATASETS:
    for block in hull_blocks(ds):

        rule:
            name:
                block_rule("hull", ds, block)
            input:
                **hull_inputs(ds, block),
            output:
                hull_files(ds, block),
            # Hulls feed the chain, in frame order; evaluations and plots can wait.
            priority: hull_priority(ds, block)
            params:
                dataset=spec_of(ds),
                frames=list(block),
                hull=hull_params(ds),
            log:
                f"results/{ds}/logs/hull/{block_name(block)}.log",
            benchmark:
                f"results/{ds}/benchmarks/hull/{block_name(block)}.tsv"
            conda:
                "../envs/perfcap.yaml"
            script:
                "../../scripts/hull.py"
