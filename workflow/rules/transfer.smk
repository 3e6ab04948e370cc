# Transfer: every source's model onto every target of its category, baked to GLB in the target's frame.


rule transfer:
    input:
        model="results/models/{category}/{source}.pt",
        mesh="results/normalized/{target}.glb",
        frame="results/normalized/{target}.json",
        features="results/features/{target}.h5",
    output:
        report(
            "results/transfer/{category}/{source}/{target}.glb",
            caption="../report/transfer.rst",
            category="Transfer",
            labels={"category": "{category}", "source": "{source}", "target": "{target}"},
        ),
    params:
        method=CFG["transfer"]["method"],
        palette=CFG["transfer"]["palette"],
        bake=BAKE_ARGS,
        version=TRITEX_VERSION,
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
        "tritex transfer {input.model:q} {input.mesh:q} {output:q} --features {input.features:q} "
        "--frame {input.frame:q} --method {params.method} --palette {params.palette} {params.bake} --threads {threads} > {log:q} 2>&1"


rule asset_sheet:
    input:
        "results/normalized/{asset}.glb",
    output:
        "results/report/sheets/{asset}.png",
    params:
        version=TRITEX_VERSION,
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
        version=TRITEX_VERSION,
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
        "tritex gallery results/report --layout {params.layout} {params.scores} --standalone {output.page:q} > {log:q} 2>&1"
