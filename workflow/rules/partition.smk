# Body-part partition of frame f's hull, trained on the fit of frame f-1.


rule partition:
    input:
        unpack(partition_inputs),
    output:
        "results/{ds}/targets/{frame}.npz",
    # The partition -> track chain is the critical path: schedule it before free jobs.
    priority: 2
    params:
        partition=partition_params,
    log:
        "results/{ds}/logs/partition/{frame}.log",
    benchmark:
        "results/{ds}/benchmarks/partition/{frame}.tsv"
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/partition.py"
