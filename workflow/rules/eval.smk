# Evaluation: the paper's protocol per pair, then metrics.csv and a per-category summary.


rule evaluate_pair:
    input:
        unpack(evaluation_inputs),
    output:
        "results/eval/pairs/{category}/{source}/{target}.json",
    params:
        gt=lambda wildcards, input: f"--gt {shlex.quote(input.gt)}" if "gt" in input.keys() else "",
        weights=EVAL_WEIGHT_ARGS,
        size=CFG["evaluation"]["size"],
        method=lambda wildcards: wildcards.get("method", METHOD),
        version=CODE_VERSION["evaluate-pair"],
    log:
        "results/logs/evaluate_pair/{category}/{source}/{target}.log",
    benchmark:
        "results/benchmarks/evaluate_pair/{category}/{source}/{target}.tsv"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=15,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "tritex evaluate-pair {input.source:q} {input.result:q} {output:q} --frame {input.frame:q} {params.gt} "
        "--label {wildcards.category:q} {wildcards.source:q} {wildcards.target:q} {params.method} "
        "--size {params.size} {params.weights} > {log:q} 2>&1"


use rule evaluate_pair as evaluate_pair_compare with:
    output:
        "results/eval/compare/{method}/{category}/{source}/{target}.json",
    log:
        "results/logs/evaluate_pair/{method}/{category}/{source}/{target}.log",
    benchmark:
        "results/benchmarks/evaluate_pair/{method}/{category}/{source}/{target}.tsv"


rule evaluate:
    input:
        evaluation_pair_files(),
    output:
        metrics="results/eval/metrics.csv",
        summary="results/eval/summary.csv",
        markdown="results/eval/summary.md",
    params:
        version=CODE_VERSION["evaluate"],
    log:
        "results/logs/evaluate.log",
    benchmark:
        "results/benchmarks/evaluate.tsv"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=10,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "tritex evaluate {input:q} --metrics {output.metrics:q} --summary {output.summary:q} "
        "--markdown {output.markdown:q} > {log:q} 2>&1"
