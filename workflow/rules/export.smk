# Exports for other tools: BVH skeleton, joint table, animated glTF mesh.


rule export:
    input:
        unpack(export_inputs),
    output:
        directory("results/{ds}/export"),
    params:
        dataset=dataset_spec,
    log:
        "results/{ds}/logs/export.log",
    benchmark:
        "results/{ds}/benchmarks/export.tsv"
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/export.py"
