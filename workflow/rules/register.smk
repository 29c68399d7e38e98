# First-frame registration of the built-in body, for datasets without a model/ folder.


rule register:
    input:
        unpack(register_inputs),
    output:
        mesh="results/{ds}/model/mesh.ply",
        skeleton="results/{ds}/model/skeleton.json",
        skinning="results/{ds}/model/skinning.npz",
        subject="results/{ds}/model/subject.npz",
        info="results/{ds}/model/register.json",
        figure=report(
            "results/{ds}/plots/register.png",
            caption="../report/register.rst",
            category="{ds}",
            subcategory="Registration",
        ),
    # The whole frame chain waits for the model.
    priority: 3
    params:
        dataset=dataset_spec,
        register=register_params,
        frames=register_frames,
    log:
        "results/{ds}/logs/register.log",
    benchmark:
        "results/{ds}/benchmarks/register.tsv"
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/register.py"
