# Synthetic datasets with ground truth, made from the built-in body, a motion and a rig.


rule synth:
    output:
        directory("results/{ds}/dataset"),
    params:
        synth=synth_params,
    log:
        "results/{ds}/logs/synth.log",
    benchmark:
        "results/{ds}/benchmarks/synth.tsv"
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/synth.py"
