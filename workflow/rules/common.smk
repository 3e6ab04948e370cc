# Config validation, the asset table and the target lists. Runs at DAG build time, in every job too:
# keep it cheap (no mesh I/O here) and free of heavy imports.
import json
import os
import re
import shlex
import sys
from pathlib import Path

sys.path.insert(0, str(Path(workflow.basedir)))
from tritex.runtime.codeversion import code_versions
from tritex.runtime.errors import ConfigError
from tritex.config.loading import NAME, asset_table, load_yaml, resolve, validate
from tritex.scene.assignment import scene_assignments, unmatched_scene_globs
from tritex.config.settings import LEARNED_CHECKPOINTS, learned_checkpoint, uses_views, weight_keys
from tritex.model.heads import HEADS
from tritex.runtime.batch import chunk_count, chunk_of, outputs_check
from tritex.transfer.methods import METHODS
from tritex.runtime.scheduler_timers import one_pending_timer
from snakemake.scheduling.job_scheduler import JobScheduler

# Snakemake's scheduler otherwise adds a wake-up timer per finished job, and a long run's submitting
# process then schedules many times a second, beside the jobs (tritex/runtime/scheduler_timers.py).
one_pending_timer(JobScheduler)

# Every rule's `> {log:q} 2>&1`: Snakemake removes a job's old log (a link itself, not its target) before
# the job, and noclobber makes bash create the log exclusively, so a link put at its name meanwhile is
# refused, never written through. The rest is Snakemake's own prefix for bash.
shell.prefix("set -euo pipefail; set -o noclobber; ")


onstart:
    # Jobs and Snakemake write below results/ by name, with no check of their own: a link in place of a
    # folder there would send every file written into it elsewhere. results/ itself may be a link (a scratch disk).
    from tritex.runtime.atomic import check_real_folders
    from tritex.runtime.errors import WriteError

    try:
        for _entry in os.scandir("results") if os.path.isdir("results") else ():
            if _entry.is_dir():
                check_real_folders(_entry.path)
    except WriteError as exc:
        raise WorkflowError(str(exc)) from None

try:
    for _path in workflow.configfiles:
        load_yaml(_path)  # Snakemake's own reading keeps the last of a duplicated key silently
    validate(config, config_name=(workflow.configfiles or ["config"])[-1])
    CFG = resolve(config)
    ASSETS = asset_table(CFG, base_dir=Path.cwd())
    SCENE_RULES = scene_assignments(CFG)
    _missing_scenes = [f"{n} ({s['file']})" for n, s in (CFG.get("scenes") or {}).items() if not Path(s["file"]).is_file()]
    if _missing_scenes:
        raise ConfigError(f"config.yaml: missing scene files: {', '.join(_missing_scenes)}")
    for _message in unmatched_scene_globs(CFG, SCENE_RULES):
        print(f"warning: {_message}", file=sys.stderr)
except ConfigError as exc:
    raise WorkflowError(str(exc)) from None

# Each rule's `version` param: a hash of the code its `tritex` subcommand runs (tritex/runtime/codeversion.py),
# so a code change reruns exactly the jobs whose outputs it can alter (Snakemake's params trigger).
CODE_VERSION = code_versions(Path(workflow.basedir) / "tritex")

SOURCES = sorted(a for a, s in ASSETS.items() if "source" in s.roles)
AUGMENT_COUNT = CFG["augment"]["count"]
PRESET = CFG["preset"]  # resolve() fills in the default preset
CATEGORIES = CFG["categories"]
# Colour fields: `transfer.method` writes results/transfer/, each of `transfer.compare` results/compare/{method}/.
METHOD = CFG["transfer"]["method"]
COMPARE = [m for m in CFG["transfer"]["compare"] if m != METHOD]
METHODS_RUN = [METHOD] + COMPARE
ALIGN = CFG["transfer"]["align"]
# What the methods run need (`tritex.transfer.methods`): a trained model, the correspondence (their own or the alignment's).
NEEDS_MODEL = any(METHODS[m].needs_model for m in METHODS_RUN)
NEEDS_MAP = any(METHODS[m].uses_map(ALIGN) for m in METHODS_RUN)
# (category, source) pairs of the category table, and (category, source, target) transfers.
PAIRS = [(c, s) for c, spec in CATEGORIES.items() for s in sorted(spec["sources"])]
MODELS = PAIRS if NEEDS_MODEL else []
TRANSFERS = [(c, s, t) for c, s in PAIRS for t in sorted(CATEGORIES[c].get("targets") or {})]
# The correspondence's descriptor per category (`correspond.learned`): the ULRSSM checkpoint for its kind (its
# `kind`, else its name), whose learned files (rule learned) correspond reads, or None for the axiomatic channels.
LEARNED = {c: learned_checkpoint(CFG["correspond"]["learned"], spec.get("kind", c)) for c, spec in CATEGORIES.items()}
ON_GPU = PRESET == "paper"


# Change detection. Snakemake's params trigger compares every params entry except functions that take
# `input`, `output`, `threads` or `resources` (docs/design.md). So every setting reaches a rule through a
# constant or a wildcards-only params entry that holds exactly what its command uses, and params
# computed from `input` carry file paths only. A setting that changes how a job runs but never what it
# writes goes through `unchecked`, so editing it reruns nothing.


def unchecked(value):
    """A params entry the params trigger skips on purpose (a function of `threads`): for settings that
    change how a job runs, never what it writes (caps that can only refuse a file, checkpoint cadence, device)."""

    def runtime_only(wildcards, threads):
        return value

    return runtime_only


def _feature_args():
    """The features stage's arguments: only what its backends read (`tritex.config.settings.FEATURE_BACKENDS`)."""
    f = CFG["features"]
    args = [f"--backend {shlex.quote(b)}" for b in f["backend"]]
    used = weight_keys(f["backend"])
    args += [f"--weights {shlex.quote(k + '=' + v)}" for k, v in sorted(f["weights"].items()) if k in used]
    if uses_views(f["backend"]):
        args += [f"--views {f['views']}", f"--view-size {f['view_size']}"]
    args.append(f"--seed {CFG['seed']}")
    return " ".join(args)


FEATURE_ARGS = _feature_args()
WEIGHTED_FEATURES = any(b in ("dino", "diff3f") for b in CFG["features"]["backend"])
FEATURE_GPU = 1 if ON_GPU and WEIGHTED_FEATURES else 0
FEATURE_MEM_MB = 16000 if WEIGHTED_FEATURES else 3000
# Only what changes a model goes into its compared params, so editing e.g. `bake` retrains nothing; the
# checkpoint cadence and the device change where and how a training runs, not the model it writes, and
# the appearance loss's weights reach only the loss that loads them (splice).
TRAIN_RUNTIME_KEYS = ("checkpoint_every", "device")
_TRAIN_UNREAD = () if CFG["train"]["appearance_loss"] == "splice" else ("appearance_weights",)
TRAIN_SETTINGS = shlex.quote(
    json.dumps(
        {k: CFG[k] for k in ("model", "triplane", "seed")}
        | {"train": {k: v for k, v in CFG["train"].items() if k not in TRAIN_RUNTIME_KEYS + _TRAIN_UNREAD}}
        | {"features": {"dims": CFG["features"]["dims"]}},
        sort_keys=True,
    )
)
TRAIN_RUNTIME = shlex.quote(json.dumps({"train": {k: CFG["train"][k] for k in TRAIN_RUNTIME_KEYS}}, sort_keys=True))
TRAIN_GPU = 1 if ON_GPU else 0
TRAIN_MEM_MB = 32000 if ON_GPU else 6000
TRAIN_MINUTES = 240 if ON_GPU else 30
# A cap that can only refuse a file never changes what normalize writes: those are unchecked. Under
# `on_exceed: simplify` the face and texture caps reduce the mesh, so they are compared then.
_REDUCING_LIMITS = ("max_faces", "max_texture_size") if CFG["limits"]["on_exceed"] == "simplify" else ()
LIMIT_ARGS = " ".join(
    [f"--on-exceed {CFG['limits']['on_exceed']}"] + [f"--{k.replace('_', '-')} {CFG['limits'][k]}" for k in _REDUCING_LIMITS]
)
LIMIT_GUARDS = " ".join(
    f"--{k.replace('_', '-')} {v}" for k, v in CFG["limits"].items() if k != "on_exceed" and k not in _REDUCING_LIMITS
)
# A vertex bake has no texture: its size, gutter and UV mode do not reach it.
BAKE_ARGS = (
    "--bake-mode {mode} --bake-size {size} --gutter {gutter} --uv-mode {uv_mode}" if CFG["bake"]["mode"] == "texture" else "--bake-mode {mode}"
).format(**CFG["bake"])
TARGETS = sorted({t for _, _, t in TRANSFERS})

# Whole datasets (tritex.runtime.batch, chunks.smk): above `batch.min_targets` targets, the targets
# that are not also sources run their per-target stages as one job per chunk; sources keep their
# per-target jobs (training reads them). CHUNK_TARGETS[k] are chunk k's targets.
_CHUNKABLE = sorted(a for a, spec in ASSETS.items() if "target" in spec.roles and "source" not in spec.roles)
CHUNKED = set(_CHUNKABLE) if len(_CHUNKABLE) > CFG["batch"]["min_targets"] else set()
CHUNK_COUNT = chunk_count(len(CHUNKED), CFG["batch"]["targets"]) if CHUNKED else 0
CHUNK_TARGETS = {}
for _t in sorted(CHUNKED):
    CHUNK_TARGETS.setdefault(chunk_of(_t, CHUNK_COUNT), []).append(_t)
CHUNK_TRANSFERS = {}
for _c, _s, _t in TRANSFERS:
    if _t in CHUNKED:
        CHUNK_TRANSFERS.setdefault(chunk_of(_t, CHUNK_COUNT), []).append((_c, _s, _t))
# The gallery shows the first `report.targets` targets of each category, and only they get pictures.
SHOWN = {c: set(sorted(spec.get("targets") or {})[: CFG["report"]["targets"]]) for c, spec in CATEGORIES.items()}
SHOWN_TARGETS = set().union(*SHOWN.values()) if SHOWN else set()
SHOWN_TRANSFERS = [(c, s, t) for c, s, t in TRANSFERS if t in SHOWN[c]]


def _names_regex(names):
    return "|".join(sorted(map(re.escape, names))) or "$^"


# The schema's name pattern (tritex.config.loading.NAME), not a list of every name: matching stays O(1)
# with thousands of targets, and unknown names still fail where the config is looked up.


wildcard_constraints:
    asset=NAME,
    source=NAME,
    category=NAME,
    target=NAME,
    scene=_names_regex(SCENE_RULES),
    part=NAME,
    k=r"\d+",
    method="|".join(METHODS),
    uid=r"[0-9a-f]{32}",
    checkpoint=_names_regex(LEARNED_CHECKPOINTS),


def asset_file(wildcards):
    return ASSETS[wildcards.asset].path


def check_model(wildcards):
    if wildcards.source not in CATEGORIES[wildcards.category]["sources"]:
        raise WorkflowError(f"{wildcards.source!r} is not a source of category {wildcards.category!r}")


def training_feature_files(wildcards):
    check_model(wildcards)
    return [f"results/features/{wildcards.source}.h5"] + [
        f"results/features/augmented/{wildcards.source}/{k}.h5" for k in range(AUGMENT_COUNT)
    ]


def training_transform_files(wildcards):
    return [f"results/augmented/{wildcards.source}/{k}.json" for k in range(AUGMENT_COUNT)]


def scene_file(wildcards):
    return CFG["scenes"][wildcards.scene]["file"]


def scene_assign_json(wildcards):
    rules = [[g, c, s] for g, c, s in SCENE_RULES[wildcards.scene]]
    return shlex.quote(json.dumps(rules))


def _scene_plan(wildcards):
    with open(checkpoints.scene_plan.get(scene=wildcards.scene).output[0]) as fh:
        return json.load(fh)


def scene_part_model(wildcards):
    """(category, source) whose model textures a scene part, from the scene's plan."""
    for part in _scene_plan(wildcards)["parts"]:
        if part["part"] == wildcards.part:
            return part["category"], part["source"]
    raise WorkflowError(f"scene {wildcards.scene}: no part {wildcards.part!r} in its plan")


def scene_parts(wildcards):
    return [f"results/scenes/{wildcards.scene}/parts/{p['part']}/textured.glb" for p in _scene_plan(wildcards)["parts"]]


def ground_truth_file(category, source, target):
    """A target's textured ground truth: configured, or the source itself for self-transfer."""
    configured = CFG["evaluation"]["ground_truth"].get(target)
    if configured:
        return configured
    if target == source or ASSETS[target].path == ASSETS[source].path:
        return ASSETS[source].path
    return None


def result_file(method, category, source, target):
    if method == METHOD:
        return f"results/transfer/{category}/{source}/{target}.glb"
    return f"results/compare/{method}/{category}/{source}/{target}.glb"


def evaluation_file(method, category, source, target):
    if method == METHOD:
        return f"results/eval/pairs/{category}/{source}/{target}.json"
    return f"results/eval/compare/{method}/{category}/{source}/{target}.json"


def sheet_file(method, category, source, target):
    if method == METHOD:
        return f"results/report/sheets/{category}/{source}/{target}.png"
    return f"results/report/sheets/compare/{method}/{category}/{source}/{target}.png"


def _eval_weight_args():
    e = CFG["evaluation"]
    args = []
    if e["inception_weights"]:
        args.append(f"--inception {shlex.quote(e['inception_weights'])}")
    if e["clip_weights"]:
        args.append(f"--clip {shlex.quote(e['clip_weights'])}")
    return " ".join(args)


EVAL_WEIGHT_ARGS = _eval_weight_args()


# The per-target files of rule `all` that per-target jobs make; chunked targets' files are made by
# their chunk jobs, whose manifests stand for them (chunk_outputs, chunks.smk).
PER_TARGET_ASSETS = sorted(set(ASSETS) - CHUNKED)
PER_TARGET_TRANSFERS = [p for p in TRANSFERS if p[2] not in CHUNKED]


def prepared_meshes():
    out = expand("results/normalized/{asset}.glb", asset=PER_TARGET_ASSETS)
    out += expand("results/simplified/{asset}.glb", asset=PER_TARGET_ASSETS)
    if NEEDS_MODEL:  # the variants only feed training
        out += expand("results/augmented/{source}/{k}.glb", source=SOURCES, k=range(AUGMENT_COUNT))
    return out


def feature_outputs():
    out = expand("results/features/{asset}.h5", asset=PER_TARGET_ASSETS)
    pictured = (set(SOURCES) | SHOWN_TARGETS) - CHUNKED  # the gallery's: sources and the targets it shows
    out += expand("results/report/features/{asset}.png", asset=sorted(pictured))
    return out


def triplane_outputs():
    """Per-asset triplanes for inspection only (no rule reads them): the `triplanes` target, not in `all`."""
    return expand("results/triplanes/{asset}.h5", asset=ASSETS)


def model_outputs():
    return [f"results/models/{c}/{s}.pt" for c, s in MODELS]


def transfer_outputs():
    return [result_file(m, c, s, t) for m in METHODS_RUN for c, s, t in PER_TARGET_TRANSFERS]


def map_outputs():
    if not NEEDS_MAP:
        return []
    return [f"results/maps/{c}/{s}/{t}.h5" for c, s, t in PER_TARGET_TRANSFERS] + [
        f"results/report/maps/{c}/{s}/{t}.png" for c, s, t in SHOWN_TRANSFERS if t not in CHUNKED
    ]


def evaluation_pair_files():
    return [evaluation_file(m, c, s, t) for m in METHODS_RUN for c, s, t in PER_TARGET_TRANSFERS]


def gallery_sections():
    """The gallery: each scene before and after, and per category one row per shown target with the source
    and every method's result in 3D viewers, its scores, and the static pictures behind toggles. A chunked
    target's files are `optional`: a target that failed is shown as not made (failures.csv names it)."""
    method, methods = METHOD, METHODS_RUN
    sections = []
    if SCENE_RULES:
        rows = [
            {
                "label": n,
                "models": [{"path": CFG["scenes"][n]["file"], "caption": f"{n}: before"}, {"path": f"results/scenes/{n}.glb", "caption": f"{n}: after"}],
                "pictures": [{"path": f"results/report/scenes/{n}.png", "caption": f"{n}: after", "toggle": "static"}],
            }
            for n in sorted(SCENE_RULES)
        ]
        sections.append({"title": "Scenes", "rows": rows})
    for cat, spec in CATEGORIES.items():
        rows, images = [], []
        for s in sorted(spec["sources"]):
            if NEEDS_MODEL:
                images.append({"path": f"results/models/{cat}/{s}_loss.png", "caption": f"{s}: training loss"})
                images.append({"path": f"results/models/{cat}/{s}_views.png", "caption": f"{s}: ground truth | prediction"})
            source = [{"path": f"results/normalized/{s}.glb", "caption": f"source {s}"}]
            source_pictures = [
                {"path": f"results/report/sheets/{s}.png", "caption": f"source {s}", "toggle": "static"},
                {"path": f"results/report/features/{s}.png", "caption": f"{s}: feature PCA", "toggle": "pca"},
            ]
            targets = sorted(SHOWN[cat])
            if not targets:
                rows.append({"label": f"source {s}", "models": source, "pictures": source_pictures})
            for t in targets:
                optional = {"optional": True} if t in CHUNKED else {}
                results = [
                    {"path": f"results/transfer/{cat}/{s}/{t}.glb" if m == method else f"results/compare/{m}/{cat}/{s}/{t}.glb", "caption": f"{t} ({m})", "method": m}
                    for m in methods
                ]
                pictures = source_pictures + [
                    {"path": sheet_file(method, cat, s, t), "caption": f"{s} -> {t} ({method})", "toggle": "static"},
                    {"path": f"results/report/features/{t}.png", "caption": f"{t}: feature PCA", "toggle": "pca"},
                ] + [
                    {"path": sheet_file(m, cat, s, t), "caption": f"{s} -> {t} ({m})", "toggle": "static"}
                    for m in COMPARE
                ]
                if NEEDS_MAP:
                    pictures.append({"path": f"results/report/maps/{cat}/{s}/{t}.png", "caption": f"{s} -> {t}: correspondence", "toggle": "map"})
                results = [r | optional for r in results]
                pictures = source_pictures + [p | optional for p in pictures[len(source_pictures):]]
                rows.append({"label": f"{s} -> {t}", "pair": [cat, s, t], "models": source + results, "pictures": pictures})
        sections.append({"title": f"Category {cat}", "rows": rows, "images": images})
    return sections


GALLERY = gallery_sections()
# Reaches `tritex gallery` on stdin (printf is a shell builtin): no limit on an argument's length applies.
GALLERY_LAYOUT = shlex.quote(json.dumps(GALLERY, sort_keys=True, separators=(",", ":")))


def gallery_inputs(wildcards):
    """Every file the gallery shows; a chunked target's through its chunks' manifests."""
    items = [im for section in GALLERY for im in section.get("images", [])]
    items += [x for section in GALLERY for row in section.get("rows", []) for x in row.get("models", []) + row.get("pictures", [])]
    return sorted({x["path"] for x in items if not x.get("optional")}) + chunk_outputs()


def scene_outputs():
    return [f"results/scenes/{n}.glb" for n in sorted(SCENE_RULES)]


def eval_outputs():
    return (["results/eval/metrics.csv"] if TRANSFERS else []) + (["results/eval/failures.csv"] if CHUNKED else [])


def all_outputs():
    return (prepared_meshes() + feature_outputs() + model_outputs() + transfer_outputs() + map_outputs() + scene_outputs()
            + chunk_outputs() + eval_outputs() + ["results/report/index.html"])
