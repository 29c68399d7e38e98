# Tracking: frame f starts from the fit of frame f-1 (the first frame is the model).


rule track:
    input:
        unpack(track_inputs),
    output:
        npz="results/{ds}/fit/{frame}.npz",
        ply="results/{ds}/fit/{frame}.ply",
    # The partition -> track chain is the critical path: schedule it before free jobs.
    priority: 2
    params:
        dataset=dataset_spec,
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
