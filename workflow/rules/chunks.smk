# Whole datasets: one job per chunk of targets and stage (tritex.runtime.batch; docs/cluster.md says why
# this design). Each stage is a record: the items of a chunk (commands.smk), the stages it reads, and
# what one job asks of a cluster. A chunk job's output is its manifest, results/chunks/{stage}/{chunk}.json;
# the per-target files are the same as the per-target rules write, and stay when a chunk reruns.
from collections import namedtuple
from functools import lru_cache

ChunkStage = namedtuple("ChunkStage", "name command items after mem_mb minutes_per_item")


def _pairs(chunk, shown=False):
    return [p for p in CHUNK_TRANSFERS.get(chunk, []) if not shown or p[2] in SHOWN[p[0]]]


def _targets(chunk, shown=False):
    return [t for t in CHUNK_TARGETS.get(chunk, []) if not shown or t in SHOWN_TARGETS]


def _learned(chunk):
    """(checkpoint, target) of the learned files a chunk's maps read: a target of two kinds may need two."""
    return sorted({(LEARNED[c], t) for c, _, t in _pairs(chunk) if LEARNED[c]})


def _chunk_stages():
    stages = [
        ChunkStage("normalize", "normalize", lambda k: [asset_normalize_item(t) for t in _targets(k)], [], 2000, 0.5),
        ChunkStage("simplify", "simplify", lambda k: [simplify_item(t, f"results/normalized/{t}.glb", f"results/simplified/{t}.glb") for t in _targets(k)], ["normalize"], 2000, 0.5),
        ChunkStage("features", "features", lambda k: [asset_features_item(t) for t in _targets(k)],
                   ["simplify"], FEATURE_MEM_MB, 2),
        ChunkStage("feature_picture", "feature-picture", lambda k: [feature_picture_item(t) for t in _targets(k, shown=True)],
                   ["features"], 2000, 0.5),
    ]
    if NEEDS_MAP and any(LEARNED.values()):
        stages.append(ChunkStage("learned", "learned", lambda k: [learned_item(*ct) for ct in _learned(k)], ["features"], 2000, 0.5))
    if NEEDS_MAP:
        stages += [
            ChunkStage("correspond", "correspond", lambda k: [correspond_item(*p) for p in _pairs(k)],
                       ["features"] + (["learned"] if any(LEARNED.values()) else []), 3000, 2),
            ChunkStage("map_picture", "map-picture", lambda k: [map_picture_item(*p) for p in _pairs(k, shown=True)],
                       ["normalize", "features", "correspond"], 2000, 0.5),
        ]
    for m in METHODS_RUN:
        reads = ["normalize", "features"] + (["correspond"] if METHODS[m].uses_map(ALIGN) else [])
        stages += [
            ChunkStage(f"transfer-{m}", "transfer", lambda k, m=m: [transfer_item(m, *p) for p in _pairs(k)], reads, 4000, 2),
            ChunkStage(f"sheet-{m}", "sheet", lambda k, m=m: [transfer_sheet_item(m, *p) for p in _pairs(k, shown=True)],
                       [f"transfer-{m}"], 2000, 0.5),
            ChunkStage(f"evaluate-{m}", "evaluate-pair", lambda k, m=m: [evaluate_pair_item(m, *p) for p in _pairs(k)],
                       ["normalize", f"transfer-{m}"], 3000, 1),
        ]
    return {s.name: s for s in stages}


CHUNK_STAGES = _chunk_stages() if CHUNKED else {}


@lru_cache(maxsize=None)
def chunk_items(stage, chunk):
    return CHUNK_STAGES[stage].items(int(chunk))


def chunk_manifest(stage, chunk):
    return f"results/chunks/{stage}/{chunk}.json"


def chunk_outputs():
    """Every chunk job's manifest, in stage order (the order failures.csv reads them in)."""
    return [chunk_manifest(s, k) for s in CHUNK_STAGES for k in sorted(CHUNK_TARGETS) if chunk_items(s, k)]


def method_results():
    """The results of `transfer.method`: the per-target files, and the manifests of the chunks that make the others."""
    per_target = [result_file(METHOD, c, s, t) for c, s, t in PER_TARGET_TRANSFERS]
    return per_target + [chunk_manifest(f"transfer-{METHOD}", k) for k in sorted(CHUNK_TRANSFERS) if f"transfer-{METHOD}" in CHUNK_STAGES]


def chunk_inputs(wildcards):
    """The manifests of the stages a chunk job reads, and the files no chunk makes (the targets' own
    meshes, the sources' prepared files and models), so Snakemake orders the jobs."""
    stage, chunk = CHUNK_STAGES[wildcards.stage], int(wildcards.chunk)
    made = {p for name in stage.after for item in chunk_items(name, chunk) for p in item["outputs"]}
    files = {p for item in chunk_items(stage.name, chunk) for p in item["inputs"]} - made
    return [chunk_manifest(name, chunk) for name in stage.after] + sorted(files)


def chunk_runtime_args(wildcards, threads):
    """Arguments that change how a chunk's commands run, never what they write (not compared: takes `threads`)."""
    return shlex.quote(LIMIT_GUARDS if wildcards.stage == "normalize" else "")


wildcard_constraints:
    stage=_names_regex(CHUNK_STAGES),
    chunk=r"\d+",


rule chunk:
    input:
        chunk_inputs,
    output:
        "results/chunks/{stage}/{chunk}.json",
    params:
        commands=lambda wildcards: shlex.quote(json.dumps(chunk_items(wildcards.stage, wildcards.chunk), separators=(",", ":"))),
        after=lambda wildcards: " ".join(chunk_manifest(s, wildcards.chunk) for s in CHUNK_STAGES[wildcards.stage].after),
        runtime=chunk_runtime_args,
        version=lambda wildcards: CODE_VERSION[CHUNK_STAGES[wildcards.stage].command],
        # changes when an output the manifest says was made is gone, so the job is planned again (batch.outputs_check)
        outputs_check=lambda wildcards: outputs_check(chunk_manifest(wildcards.stage, wildcards.chunk)),
    log:
        "results/logs/chunks/{stage}/{chunk}.log",
    benchmark:
        "results/benchmarks/chunks/{stage}/{chunk}.tsv"
    threads: 1
    retries: 2  # an item that kills the process fails on the next attempt, and the rest of the chunk runs
    resources:
        mem_mb=lambda wildcards, attempt: CHUNK_STAGES[wildcards.stage].mem_mb * attempt,
        runtime=lambda wildcards: max(10, round(CHUNK_STAGES[wildcards.stage].minutes_per_item * len(chunk_items(wildcards.stage, wildcards.chunk)))),
        gpu=lambda wildcards: FEATURE_GPU if wildcards.stage == "features" else 0,
    conda:
        "../../envs/tritex.yaml"
    shell:
        # the items reach `tritex batch` on stdin (printf is a shell builtin): no argument length limit applies
        "printf '%s' {params.commands} | tritex batch {wildcards.stage} {output:q} --items - "
        "--stamps results/chunks/{wildcards.stage}/stamps --code-version {params.version} --after {params.after} "
        "--item-args={params.runtime} --outputs-check={params.outputs_check:q} --threads {threads} > {log:q} 2>&1"


rule failures:
    input:
        chunk_outputs(),
    output:
        "results/eval/failures.csv",
    params:
        version=CODE_VERSION["failures"],
    log:
        "results/logs/failures.log",
    benchmark:
        "results/benchmarks/failures.tsv"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=10,
    conda:
        "../../envs/tritex.yaml"
    shell:
        "tritex failures {input:q} --out {output:q} > {log:q} 2>&1"
