# Dataset validation, failing on any bad input before anything is made from it. Each
# stage depends on the checks of the files it reads (the cameras and model; a frame's
# silhouettes), so a corrected silhouette reruns its block of frames and what follows,
# nothing else; and on the whole dataset's check as an ancient input, so one bad file
# stops every stage of the dataset (the default profile keeps going past failed jobs).


rule check_dataset:
    input:
        unpack(check_input),
    output:
        "results/{ds}/check/dataset.txt",
    # Checks go first: a bad input stops the run before any model, hull or fit.
    priority: 10
    params:
        dataset=dataset_spec,
        frames=[],
    log:
        "results/{ds}/logs/check/dataset.log",
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/check.py"


# The frames' silhouettes, checked in the blocks the track jobs use (Python's start and
# the imports cost more than reading a frame's silhouettes): a corrected silhouette
# reruns its block's checks and hulls, and the tracking from that block on.
for ds in DATASETS:
    for block in chain_blocks(ds):

        rule:
            name:
                block_rule("check_frames", ds, block)
            input:
                recorded_files(ds, block),
            output:
                block_checks(ds, block),
            priority: 10
            params:
                dataset=spec_of(ds),
                frames=list(block),
            log:
                f"results/{ds}/logs/check/{block_name(block)}.log",
            benchmark:
                f"results/{ds}/benchmarks/check/{block_name(block)}.tsv"
            conda:
                "../envs/perfcap.yaml"
            script:
                "../../scripts/check.py"


rule check:
    input:
        dataset="results/{ds}/check/dataset.txt",
        frames=frame_check_files,
    output:
        "results/{ds}/check.txt",
    priority: 10
    log:
        "results/{ds}/logs/check.log",
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/check_summary.py"
