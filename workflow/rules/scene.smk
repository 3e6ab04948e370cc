# Scene stylization. A checkpoint plans each scene (which unique meshes go to which model); every
# part is then its own chain of jobs (normalize, simplify, features, transfer) so Snakemake runs
# them in parallel and caches them; an assemble job writes the scene with hierarchy and transforms kept.


checkpoint scene_plan:
    input:
        scene_file,
    output:
        "results/scenes/{scene}/plan.json",
    params:
        assign=scene_assign_json,
        version=CODE_VERSION["scene-plan"],
    log:
        "results/logs/scene_plan/{scene}.log",
    benchmark:
        "results/benchmarks/scene_plan/{scene}.tsv"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "tritex scene-plan {input:q} {output:q} --assign {params.assign} > {log:q} 2>&1; "
        "grep '^warning' {log:q} >&2 || true"


rule scene_extract:
    input:
        scene=scene_file,
        plan="results/scenes/{scene}/plan.json",
    output:
        "results/scenes/{scene}/parts/{part}/raw.glb",
    params:
        version=CODE_VERSION["scene-extract"],
    log:
        "results/logs/scene_extract/{scene}/{part}.log",
    benchmark:
        "results/benchmarks/scene_extract/{scene}/{part}.tsv"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "tritex scene-extract {input.scene:q} {input.plan:q} {wildcards.part:q} {output:q} > {log:q} 2>&1"


use rule normalize as scene_normalize with:
    input:
        "results/scenes/{scene}/parts/{part}/raw.glb",
    output:
        mesh="results/scenes/{scene}/parts/{part}/normalized.glb",
        transform="results/scenes/{scene}/parts/{part}/normalized.json",
    log:
        "results/logs/scene_normalize/{scene}/{part}.log",
    benchmark:
        "results/benchmarks/scene_normalize/{scene}/{part}.tsv"


use rule simplify as scene_simplify with:
    input:
        "results/scenes/{scene}/parts/{part}/normalized.glb",
    output:
        "results/scenes/{scene}/parts/{part}/simplified.glb",
    log:
        "results/logs/scene_simplify/{scene}/{part}.log",
    benchmark:
        "results/benchmarks/scene_simplify/{scene}/{part}.tsv"


use rule features as scene_features with:
    input:
        "results/scenes/{scene}/parts/{part}/simplified.glb",
    output:
        "results/scenes/{scene}/parts/{part}/features.h5",
    log:
        "results/logs/scene_features/{scene}/{part}.log",
    benchmark:
        "results/benchmarks/scene_features/{scene}/{part}.tsv"


use rule learned as scene_learned with:
    input:
        "results/scenes/{scene}/parts/{part}/features.h5",
    output:
        "results/scenes/{scene}/parts/{part}/learned/{checkpoint}.h5",
    log:
        "results/logs/scene_learned/{scene}/{part}/{checkpoint}.log",
    benchmark:
        "results/benchmarks/scene_learned/{scene}/{part}/{checkpoint}.tsv"


use rule transfer as scene_transfer with:
    input:
        lambda wildcards: transfer_wildcards_item(wildcards)["inputs"],
    output:
        "results/scenes/{scene}/parts/{part}/textured.glb",
    log:
        "results/logs/scene_transfer/{scene}/{part}.log",
    benchmark:
        "results/benchmarks/scene_transfer/{scene}/{part}.tsv"


rule scene_assemble:
    input:
        scene=scene_file,
        plan="results/scenes/{scene}/plan.json",
        parts=scene_parts,
    output:
        "results/scenes/{scene}.glb",
    params:
        version=CODE_VERSION["scene-assemble"],
    log:
        "results/logs/scene_assemble/{scene}.log",
    benchmark:
        "results/benchmarks/scene_assemble/{scene}.tsv"
    threads: 1
    resources:
        mem_mb=4000,
        runtime=10,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "tritex scene-assemble {input.scene:q} {input.plan:q} {output:q} --parts {input.parts:q} > {log:q} 2>&1"


rule scene_picture:
    input:
        "results/scenes/{scene}.glb",
    output:
        report("results/report/scenes/{scene}.png", caption="../report/scene.rst", category="Scenes", labels={"scene": "{scene}"}),
    params:
        version=CODE_VERSION["scene-picture"],
    log:
        "results/logs/scene_picture/{scene}.log",
    benchmark:
        "results/benchmarks/scene_picture/{scene}.tsv"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "tritex scene-picture {input:q} {output:q} > {log:q} 2>&1"
