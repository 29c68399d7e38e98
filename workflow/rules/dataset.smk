# Dataset validation: the summary of `perfcap check`, failing on any bad input.


rule check:
    input:
        dataset_input,
    output:
        "results/{ds}/check.txt",
    params:
        dataset=dataset_spec,
        allow_missing=allows_missing_views,
    log:
        "results/{ds}/logs/check.log",
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/check.py"
