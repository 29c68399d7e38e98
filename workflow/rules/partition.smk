# Body-part partition of frame f's hull, trained on the fit of frame f-1.


rule partition:
    input:
        unpack(partition_inputs),
    output:
        "results/{ds}/targets/{frame}.npz",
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
