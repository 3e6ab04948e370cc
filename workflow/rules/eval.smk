# Evaluation: the paper's protocol per pair, then metrics.csv and a per-category summary.


rule evaluate_pair:
    input:
        lambda wildcards: evaluate_wildcards_item(wildcards)["inputs"],
    output:
        "results/eval/pairs/{category}/{source}/{target}.json",
    params:
        command=lambda wildcards: command(evaluate_wildcards_item(wildcards), "evaluate-pair"),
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
        "tritex evaluate-pair {params.command} > {log:q} 2>&1"


use rule evaluate_pair as evaluate_pair_compare with:
    output:
        "results/eval/compare/{method}/{category}/{source}/{target}.json",
    log:
        "results/logs/evaluate_pair/{method}/{category}/{source}/{target}.log",
    benchmark:
        "results/benchmarks/evaluate_pair/{method}/{category}/{source}/{target}.tsv"


rule evaluate:
    input:
        pairs=evaluation_pair_files(),
        chunks=[m for m in chunk_outputs() if "/evaluate-" in m],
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
        "tritex evaluate {input.pairs:q} --chunks {input.chunks:q} --metrics {output.metrics:q} --summary {output.summary:q} "
        "--markdown {output.markdown:q} > {log:q} 2>&1"
