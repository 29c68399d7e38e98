# Visual hull per frame (independent frames: these run in parallel).


rule hull:
    input:
        unpack(frame_checks),
        dataset=frame_input,
    output:
        "results/{ds}/hull/{frame}.ply",
    # Hulls feed the chain; evaluations and plots can wait.
    priority: 1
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
