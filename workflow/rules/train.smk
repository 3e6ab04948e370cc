# Per-source training: one model per (category, source), resumable from its partial checkpoint.


rule train:
    input:
        source="results/normalized/{source}.glb",
        normalization="results/normalized/{source}.json",
        features=training_feature_files,
        transforms=training_transform_files,
    output:
        model="results/models/{category}/{source}.pt",
        loss=report(
            "results/models/{category}/{source}_loss.png",
            caption="../report/training.rst",
            category="Training",
            labels={"category": "{category}", "source": "{source}", "figure": "loss"},
        ),
        views=report(
            "results/models/{category}/{source}_views.png",
            caption="../report/training.rst",
            category="Training",
            labels={"category": "{category}", "source": "{source}", "figure": "views"},
        ),
    params:
        preset=CFG["preset"],
        settings=TRAIN_SETTINGS,
        runtime_settings=unchecked(TRAIN_RUNTIME),
        version=CODE_VERSION["train"],
    log:
        "results/logs/train/{category}/{source}.log",
    benchmark:
        "results/benchmarks/train/{category}/{source}.tsv"
    threads: 2
    resources:
        mem_mb=lambda wildcards, attempt: TRAIN_MEM_MB * attempt,
        runtime=TRAIN_MINUTES,
        gpu=TRAIN_GPU,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "tritex train {input.source:q} {output.model:q} --features {input.features:q} "
        "--transforms {input.transforms:q} --normalization {input.normalization:q} "
        "--preset {params.preset} --settings {params.settings} --settings {params.runtime_settings} "
        "--threads {threads} > {log:q} 2>&1"
