# Silhouettes of a video dataset: each camera's empty scene learnt once from its plate,
# then per frame every view segmented and made to agree with the others. The PNGs go to
# results/{ds}/silhouettes/<camera>/<frame>.png; the frame's JSON record is written last
# and is what later stages depend on.


rule background:
    input:
        recording=recording_input,
        own_checks="results/{ds}/check/dataset.txt",
    output:
        "results/{ds}/background.npz",
    params:
        dataset=dataset_spec,
        silhouettes=silhouettes_params,
    log:
        "results/{ds}/logs/background.log",
    benchmark:
        "results/{ds}/benchmarks/background.tsv"
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/background.py"


rule silhouettes:
    input:
        unpack(silhouettes_inputs),
    output:
        "results/{ds}/silhouettes/{frame}.json",
    # Silhouettes feed every frame's chain.
    priority: 2
    params:
        dataset=dataset_spec,
        silhouettes=silhouettes_params,
    log:
        "results/{ds}/logs/silhouettes/{frame}.log",
    benchmark:
        "results/{ds}/benchmarks/silhouettes/{frame}.tsv"
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/silhouettes.py"


rule silhouettes_plot:
    input:
        record="results/{ds}/silhouettes/{frame}.json",
        recording=recording_input,
    output:
        report(
            "results/{ds}/plots/silhouettes_{frame}.png",
            caption="../report/silhouettes.rst",
            category="{ds}",
            subcategory="Silhouettes",
        ),
    params:
        dataset=dataset_spec,
    log:
        "results/{ds}/logs/plots/silhouettes_{frame}.log",
    benchmark:
        "results/{ds}/benchmarks/plots/silhouettes_{frame}.tsv"
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/silhouettes_plot.py"
