# Evaluation: metrics per frame (in parallel), then the sequence table and summary.


rule evaluate_frame:
    input:
        unpack(evaluate_frame_inputs),
    output:
        "results/{ds}/eval/frames/{frame}.json",
    params:
        dataset=dataset_spec,
    log:
        "results/{ds}/logs/evaluate/{frame}.log",
    benchmark:
        "results/{ds}/benchmarks/evaluate/{frame}.tsv"
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/evaluate_frame.py"


rule evaluate:
    input:
        frames=evaluated_frames,
        benchmarks=stage_benchmarks,
    output:
        metrics=report(
            "results/{ds}/eval/metrics.csv",
            caption="../report/metrics.rst",
            category="{ds}",
            subcategory="Accuracy",
        ),
        summary="results/{ds}/eval/summary.json",
    log:
        "results/{ds}/logs/evaluate.log",
    conda:
        "../envs/perfcap.yaml"
    script:
        "../../scripts/evaluate.py"
