# Transfer: every source's model onto every target of its category, baked to GLB in the target's frame.


rule correspond:
    input:
        lambda wildcards: correspond_item(wildcards.category, wildcards.source, wildcards.target)["inputs"],
    output:
        "results/maps/{category}/{source}/{target}.h5",
    params:
        command=lambda wildcards: command(correspond_item(wildcards.category, wildcards.source, wildcards.target), "correspond"),
        version=CODE_VERSION["correspond"],
    log:
        "results/logs/correspond/{category}/{source}/{target}.log",
    benchmark:
        "results/benchmarks/correspond/{category}/{source}/{target}.tsv"
    threads: 1
    resources:
        mem_mb=lambda wildcards, attempt: 3000 * attempt,
        runtime=20,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "tritex correspond {params.command} --threads {threads} > {log:q} 2>&1"


rule map_picture:
    input:
        source="results/normalized/{source}.glb",
        target="results/normalized/{target}.glb",
        source_features="results/features/{source}.h5",
        target_features="results/features/{target}.h5",
        map="results/maps/{category}/{source}/{target}.h5",
    output:
        report(
            "results/report/maps/{category}/{source}/{target}.png",
            caption="../report/map.rst",
            category="Correspondence",
            subcategory="{category}",
            labels={"source": "{source}", "target": "{target}"},
        ),
    params:
        command=lambda wildcards: command(map_picture_item(wildcards.category, wildcards.source, wildcards.target), "map-picture"),
        version=CODE_VERSION["map-picture"],
    log:
        "results/logs/map_picture/{category}/{source}/{target}.log",
    benchmark:
        "results/benchmarks/map_picture/{category}/{source}/{target}.tsv"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "tritex map-picture {params.command} > {log:q} 2>&1"


rule transfer:
    input:
        lambda wildcards: transfer_wildcards_item(wildcards)["inputs"],
    output:
        report(
            "results/transfer/{category}/{source}/{target}.glb",
            caption="../report/transfer.rst",
            category="Transfer",
            labels={"category": "{category}", "source": "{source}", "target": "{target}"},
        ),
    params:
        command=lambda wildcards: command(transfer_wildcards_item(wildcards), "transfer"),
        version=CODE_VERSION["transfer"],
    log:
        "results/logs/transfer/{category}/{source}/{target}.log",
    benchmark:
        "results/benchmarks/transfer/{category}/{source}/{target}.tsv"
    threads: 1
    resources:
        mem_mb=lambda wildcards, attempt: 4000 * attempt,
        runtime=30,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "tritex transfer {params.command} --threads {threads} > {log:q} 2>&1"


use rule transfer as transfer_compare with:
    output:
        report(
            "results/compare/{method}/{category}/{source}/{target}.glb",
            caption="../report/transfer.rst",
            category="Transfer",
            labels={"method": "{method}", "category": "{category}", "source": "{source}", "target": "{target}"},
        ),
    log:
        "results/logs/transfer/{method}/{category}/{source}/{target}.log",
    benchmark:
        "results/benchmarks/transfer/{method}/{category}/{source}/{target}.tsv"


rule asset_sheet:
    input:
        "results/normalized/{asset}.glb",
    output:
        "results/report/sheets/{asset}.png",
    params:
        version=CODE_VERSION["sheet"],
    log:
        "results/logs/asset_sheet/{asset}.log",
    benchmark:
        "results/benchmarks/asset_sheet/{asset}.tsv"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "tritex sheet {input:q} {output:q} > {log:q} 2>&1"


use rule asset_sheet as transfer_sheet with:
    input:
        "results/transfer/{category}/{source}/{target}.glb",
    output:
        report(
            "results/report/sheets/{category}/{source}/{target}.png",
            caption="../report/transfer.rst",
            category="Transfer",
            subcategory="{category}",
            labels={"source": "{source}", "target": "{target}"},
        ),
    log:
        "results/logs/transfer_sheet/{category}/{source}/{target}.log",
    benchmark:
        "results/benchmarks/transfer_sheet/{category}/{source}/{target}.tsv"


use rule asset_sheet as compare_sheet with:
    input:
        "results/compare/{method}/{category}/{source}/{target}.glb",
    output:
        report(
            "results/report/sheets/compare/{method}/{category}/{source}/{target}.png",
            caption="../report/transfer.rst",
            category="Transfer",
            subcategory="{category}",
            labels={"method": "{method}", "source": "{source}", "target": "{target}"},
        ),
    log:
        "results/logs/transfer_sheet/{method}/{category}/{source}/{target}.log",
    benchmark:
        "results/benchmarks/transfer_sheet/{method}/{category}/{source}/{target}.tsv"


rule gallery:
    input:
        gallery_inputs,
        eval_outputs(),
    output:
        index="results/report/index.html",
        page=report("results/report/gallery.html", caption="../report/gallery.rst", category="Gallery"),
    params:
        layout=GALLERY_LAYOUT,
        scores="--scores results/eval/metrics.csv" if TRANSFERS else "",
        version=CODE_VERSION["gallery"],
    log:
        "results/logs/gallery.log",
    benchmark:
        "results/benchmarks/gallery.tsv"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=10,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "printf '%s' {params.layout} | tritex gallery results/report --layout - {params.scores} --standalone {output.page:q} > {log:q} 2>&1"
