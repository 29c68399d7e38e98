# The reference model prepared for tracking: patches, blend weights, bone binding.


rule model:
    input:
        unpack(model_inputs),
    output:
        "results/{ds}/model.npz",
    # Every frame's track job waits for the model: make it before the hulls.
    priority: 3
    params:
        dataset=dataset_spec,
        model=model_params,
    log:
        "results/{ds}/logs/model.log",
    benchmark:
        "results/{ds}/benchmarks/model.tsv"
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/model.py"
