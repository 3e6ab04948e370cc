# Semantic features per vertex (HDF5), the learned features the correspondence reads, their PCA picture, and the
# per-asset triplane.


rule features:
    input:
        "results/simplified/{asset}.glb",
    output:
        "results/features/{asset}.h5",
    params:
        command=lambda wildcards: command(features_wildcards_item(wildcards), "features"),
        version=CODE_VERSION["features"],
    log:
        "results/logs/features/{asset}.log",
    benchmark:
        "results/benchmarks/features/{asset}.tsv"
    threads: 1
    resources:
        mem_mb=lambda wildcards, attempt: FEATURE_MEM_MB * attempt,
        runtime=60,
        gpu=FEATURE_GPU,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "tritex features {params.command} --threads {threads} > {log:q} 2>&1"


use rule features as features_augmented with:
    input:
        "results/augmented/{source}/{k}.glb",
    output:
        "results/features/augmented/{source}/{k}.h5",
    log:
        "results/logs/features/augmented/{source}/{k}.log",
    benchmark:
        "results/benchmarks/features/augmented/{source}/{k}.tsv"


rule learned:
    input:
        "results/features/{asset}.h5",
    output:
        "results/learned/{checkpoint}/{asset}.h5",
    params:
        command=lambda wildcards: command(learned_wildcards_item(wildcards), "learned"),
        version=CODE_VERSION["learned"],
    log:
        "results/logs/learned/{checkpoint}/{asset}.log",
    benchmark:
        "results/benchmarks/learned/{checkpoint}/{asset}.tsv"
    threads: 1
    resources:
        mem_mb=lambda wildcards, attempt: 2000 * attempt,  # 0.47-0.57 GB max RSS on the demo's meshes
        runtime=10,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "tritex learned {params.command} --threads {threads} > {log:q} 2>&1"


rule feature_picture:
    input:
        "results/features/{asset}.h5",
    output:
        report(
            "results/report/features/{asset}.png",
            caption="../report/features.rst",
            category="Features",
            labels={"asset": "{asset}"},
        ),
    params:
        command=lambda wildcards: command(feature_picture_item(wildcards.asset), "feature-picture"),
        version=CODE_VERSION["feature-picture"],
    log:
        "results/logs/feature_picture/{asset}.log",
    benchmark:
        "results/benchmarks/feature_picture/{asset}.tsv"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "tritex feature-picture {params.command} > {log:q} 2>&1"


rule triplane:
    input:
        "results/features/{asset}.h5",
    output:
        "results/triplanes/{asset}.h5",
    params:
        resolution=CFG["triplane"]["resolution"],
        dims=CFG["features"]["dims"],
        pe=CFG["triplane"]["pe_frequencies"],
        version=CODE_VERSION["triplane"],
    log:
        "results/logs/triplane/{asset}.log",
    benchmark:
        "results/benchmarks/triplane/{asset}.tsv"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "tritex triplane {input:q} {output:q} --resolution {params.resolution} --dims {params.dims} "
        "--pe-frequencies {params.pe} > {log:q} 2>&1"
