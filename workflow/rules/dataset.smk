# Dataset validation, failing on any bad input before anything is made from it. Each
# stage depends on the checks of the files it reads (the cameras and model; a frame's
# silhouettes), so a corrected silhouette reruns that frame and what follows, nothing
# else; and on the whole dataset's check as an ancient input, so one bad file stops
# every stage of the dataset (the default profile keeps going past failed jobs).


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


rule check_frame:
    input:
        frame_input,
    output:
        "results/{ds}/check/{frame}.txt",
    priority: 10
    params:
        dataset=dataset_spec,
        frames=checked_frame,
    log:
        "results/{ds}/logs/check/{frame}.log",
    benchmark:
        "results/{ds}/benchmarks/check/{frame}.tsv"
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
