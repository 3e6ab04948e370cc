# Mesh stages: (fetch_objaverse) -> normalize -> simplify -> augment (sources only).


rule fetch_objaverse:
    output:
        "resources/objaverse/{uid}.glb",
    log:
        "results/logs/fetch_objaverse/{uid}.log",
    benchmark:
        "results/benchmarks/fetch_objaverse/{uid}.tsv"
    threads: 1
    conda:
        "../../envs/tritex.yaml"
    resources:
        mem_mb=1000,
        runtime=30,
    shell:
        "tritex fetch-objaverse {wildcards.uid} --cache resources/objaverse > {log:q} 2>&1"


rule normalize:
    input:
        asset_file,
    output:
        mesh="results/normalized/{asset}.glb",
        transform="results/normalized/{asset}.json",
    params:
        command=lambda wildcards: command(normalize_wildcards_item(wildcards), "normalize"),
        guards=unchecked(LIMIT_GUARDS),
        version=CODE_VERSION["normalize"],
    log:
        "results/logs/normalize/{asset}.log",
    benchmark:
        "results/benchmarks/normalize/{asset}.tsv"
    threads: 1
    conda:
        "../../envs/tritex.yaml"
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "tritex normalize {params.command} {params.guards} > {log:q} 2>&1"


rule simplify:
    input:
        "results/normalized/{asset}.glb",
    output:
        "results/simplified/{asset}.glb",
    params:
        command=lambda wildcards: command(simplify_wildcards_item(wildcards), "simplify"),
        version=CODE_VERSION["simplify"],
    log:
        "results/logs/simplify/{asset}.log",
    benchmark:
        "results/benchmarks/simplify/{asset}.tsv"
    threads: 1
    conda:
        "../../envs/tritex.yaml"
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "tritex simplify {params.command} > {log:q} 2>&1"


rule augment:
    input:
        "results/simplified/{source}.glb",
    output:
        mesh="results/augmented/{source}/{k}.glb",
        transform="results/augmented/{source}/{k}.json",
    params:
        seed=CFG["seed"],
        scale=" ".join(map(str, CFG["augment"]["scale"])),
        rotation=CFG["augment"]["rotation_deg"],
        anisotropic="--anisotropic" if CFG["augment"]["anisotropic"] else "",
        version=CODE_VERSION["augment"],
    log:
        "results/logs/augment/{source}/{k}.log",
    benchmark:
        "results/benchmarks/augment/{source}/{k}.tsv"
    threads: 1
    conda:
        "../../envs/tritex.yaml"
    resources:
        mem_mb=1000,
        runtime=5,
    shell:
        "tritex augment {input:q} {output.mesh:q} --transform {output.transform:q} --index {wildcards.k} "
        "--seed {params.seed} --scale {params.scale} --rotation {params.rotation} {params.anisotropic} > {log:q} 2>&1"
