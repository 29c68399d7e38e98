# Figures for `snakemake --report`: sequence plots, and per chosen frame the silhouette
# overlays and a picture of the fitted mesh and skeleton.


rule plots:
    input:
        unpack(plot_inputs),
    output:
        error_curves=report(
            "results/{ds}/plots/error_curves.png",
            caption="../report/error_curves.rst",
            category="{ds}",
            subcategory="Accuracy",
        ),
        bone_lengths=report(
            "results/{ds}/plots/bone_lengths.png",
            caption="../report/bone_lengths.rst",
            category="{ds}",
            subcategory="Skeleton",
        ),
        animation=report(
            "results/{ds}/plots/animation.gif",
            caption="../report/animation.rst",
            category="{ds}",
            subcategory="Sequence",
        ),
    params:
        dataset=dataset_spec,
        animation_frames=60,
    log:
        "results/{ds}/logs/plots.log",
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/plots.py"


rule frame_plots:
    input:
        unpack(frame_checks),
        fit="results/{ds}/fit/{frame}.npz",
        model="results/{ds}/model.npz",
        dataset=frame_input,
    output:
        overlay=report(
            "results/{ds}/plots/overlay_{frame}.png",
            caption="../report/overlay.rst",
            category="{ds}",
            subcategory="Silhouettes",
        ),
        mesh=report(
            "results/{ds}/plots/mesh_{frame}.png",
            caption="../report/mesh.rst",
            category="{ds}",
            subcategory="Meshes",
        ),
    params:
        dataset=dataset_spec,
    log:
        "results/{ds}/logs/plots/{frame}.log",
    benchmark:
        "results/{ds}/benchmarks/plots/{frame}.tsv"
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/frame_plots.py"
