# Visual hull per frame (independent frames: these run in parallel).


rule hull:
    input:
        unpack(frame_checks),
        dataset=frame_input,
    output:
        "results/{ds}/hull/{frame}.ply",
    # Hulls feed the chain, in frame order; evaluations and plots can wait.
    priority: hull_priority
    params:
        dataset=dataset_spec,
        hull=hull_params,
    log:
        "results/{ds}/logs/hull/{frame}.log",
    benchmark:
        "results/{ds}/benchmarks/hull/{frame}.tsv"
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/hull.py"
