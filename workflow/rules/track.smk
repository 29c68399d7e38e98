# Tracking: frame f starts from the fit of frame f-1 (the first frame is the model).
# One job per frame sorts the hull's points into body parts (the partition, trained on
# fit f-1) and fits the model to them: every frame waits for the previous fit, and a
# second job per frame would pay a process start and the imports again on that chain.


rule track:
    input:
        unpack(track_inputs),
    output:
        targets="results/{ds}/targets/{frame}.npz",
        npz="results/{ds}/fit/{frame}.npz",
        ply="results/{ds}/fit/{frame}.ply",
    # The chain is the critical path: schedule it before free jobs.
    priority: 2
    params:
        dataset=dataset_spec,
        partition=partition_params,
        track=track_params,
        register=register_params,
    log:
        "results/{ds}/logs/track/{frame}.log",
    benchmark:
        "results/{ds}/benchmarks/track/{frame}.tsv"
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/track.py"
